"""The ray backend's speed-up from one node to two, measured on this machine.

    python -m ahtbench.backends.speedup --partners 'chef-*' --episodes 20 --json speedup.json

starts a Ray test cluster on loopback (`ray.cluster_utils.Cluster`) of one node, then of two,
each node with --cpus CPUs, and times the same `evaluate --backend ray --address` on each (a
fresh results file every time, so the chef's and the floor's reference runs are played too).
It prints both wall times, their ratio, and whether the stored numbers are the same. On one
machine the nodes share its cores: the ratio says how well the work spreads over nodes, not
what a cluster of machines would gain.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from ahtbench.backends.ray_cluster import import_ray
from ahtbench.errors import UserError

DEFAULT_SUBMISSION = Path(__file__).resolve().parents[2] / "agents/examples/torch_policy_agent.py"


def _episodes(db: Path) -> list[tuple]:
    """(name, partner, layout, seat, seed, episode, return) of every episode, sorted."""
    from ahtbench.store import Store

    with Store(db, readonly=True) as store:
        df = store.episodes()
    columns = ["name", "partner_id", "layout", "seat", "seed", "episode", "return"]
    return sorted(df[columns].itertuples(index=False, name=None))


def time_on_nodes(nodes: int, cpus: int, config_args: dict) -> tuple[float, list[tuple]]:
    """Wall seconds of one evaluation on a fresh loopback cluster of `nodes` nodes."""
    from ray.cluster_utils import Cluster

    from ahtbench.evaluate import EvalConfig, evaluate

    ray = import_ray()
    cluster = Cluster(
        initialize_head=True, head_node_args={"num_cpus": cpus, "include_dashboard": False}
    )
    try:
        for _ in range(nodes - 1):
            cluster.add_node(num_cpus=cpus)
        cluster.wait_for_nodes()
        with tempfile.TemporaryDirectory() as tmp:
            db = Path(tmp) / "results.sqlite"
            config = EvalConfig(
                **config_args,
                db=str(db),
                backend="ray",
                address=cluster.address,
                workers=nodes * cpus,
            )
            start = time.perf_counter()
            evaluate(config)
            wall = time.perf_counter() - start
            return wall, _episodes(db)
    finally:
        ray.shutdown()
        cluster.shutdown()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m ahtbench.backends.speedup",
        description="Time the same evaluation on a loopback Ray cluster of 1 and of 2 nodes.",
    )
    p.add_argument("--submission", default=str(DEFAULT_SUBMISSION), help="agent file")
    p.add_argument("--layouts", nargs="+", metavar="LAYOUT", help="default: all five")
    p.add_argument("--partners", default="*", metavar="GLOB", help="held-out partner glob")
    p.add_argument("--episodes", type=int, default=20, help="episodes per seat (default: 20)")
    p.add_argument("--cpus", type=int, default=1, help="CPUs of each node (default: 1)")
    p.add_argument("--json", type=Path, metavar="PATH", help="also write the figures here")
    args = p.parse_args(argv)
    try:
        config_args = {
            "path": args.submission,
            "layouts": tuple(args.layouts) if args.layouts else None,
            "partners": args.partners,
            "episodes": args.episodes,
        }
        one, one_episodes = time_on_nodes(1, args.cpus, config_args)
        two, two_episodes = time_on_nodes(2, args.cpus, config_args)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    result = {
        "cpus_per_node": args.cpus,
        "wall_s_1_node": round(one, 2),
        "wall_s_2_nodes": round(two, 2),
        "speedup": round(one / two, 3),
        "episodes_stored": len(one_episodes),
        "same_numbers": one_episodes == two_episodes,
    }
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
