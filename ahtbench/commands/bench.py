"""`ahtbench bench`: throughput measurements (`bench env`, `bench train`, `bench evaluate`)."""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

from rich.table import Table

from ahtbench.bench import throughput as bench
from ahtbench.commands import output
from ahtbench.overcooked.layouts import get_layout


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "bench", help="measure throughput", description="Measure throughput on this machine."
    )
    kinds = p.add_subparsers(dest="bench", metavar="KIND", required=True)
    env = kinds.add_parser(
        "env",
        help="engine env-steps/s with random actions and observations",
        description="Step B games with random joint actions and compute both seats' observations "
        "every step. One env step = one joint transition of one game.",
    )
    env.add_argument("--layout", default="cramped_room", help="layout (default: cramped_room)")
    env.add_argument(
        "--batch", type=int, default=1024, help="games stepped together (default: 1024)"
    )
    env.add_argument("--steps", type=int, default=2000, help="steps to time (default: 2000)")
    env.add_argument("--seed", type=int, default=0)
    env.add_argument(
        "--jaxmarl",
        action="store_true",
        help="also time JaxMARL 0.2.0's jit(vmap(step)) and jit(vmap(step_env)) in lax.scan "
        "on the same machine (needs the parity extra)",
    )
    output.add_json_option(env, "the figures")
    env.set_defaults(run=run_env)

    tr = kinds.add_parser(
        "train",
        help="PPO self-play env-steps/s with the default config (or another batch shape)",
        description="Train self-play PPO with the default config for a number of env steps and "
        "report the rate, updates included, and the mean return of the last episodes.",
    )
    tr.add_argument("--layout", default="cramped_room", help="layout (default: cramped_room)")
    tr.add_argument(
        "--steps", type=int, default=200_000, help="env steps to train (default: 200000)"
    )
    tr.add_argument("--threads", type=int, default=2, help="torch threads (default: 2)")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument(
        "--members",
        type=int,
        default=1,
        help="self-play agents trained side by side in one batched network; the rate counts "
        "the env steps of all of them (default: 1)",
    )
    for name, what in (
        ("games", "games per agent played in parallel"),
        ("rollout-steps", "steps per game between updates"),
        ("minibatches", "minibatches per pass over a rollout"),
    ):
        tr.add_argument(f"--{name}", type=int, help=f"{what} (default: the trainer's)")
    tr.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change a PPO hyperparameter from the trainer's default, as a full-budget recipe "
        f"does (repeatable): {', '.join(RECIPE_FIELDS)}; e.g. --set shaped_reward_fraction=1.0 "
        "(counter_circuit's full recipe)",
    )
    output.add_json_option(tr, "the figures")
    add_against_options(
        tr,
        "the training rate (env steps/s), the training seconds and the last mean return, each "
        "side run with the options given here",
    )
    tr.set_defaults(run=run_train, parser=tr)

    ev = kinds.add_parser(
        "evaluate",
        help="wall time of a full evaluation of the bundled MLP policy, and where it goes",
        description="Evaluate the bundled MLP policy (agents/examples/torch_policy_agent.py) on "
        "all five layouts with every held-out partner, in a new temporary results file, twice: "
        "first as a fresh user does (the reference runs come from the bundled "
        "leaderboard/results.sqlite, or are computed where it lacks them), then under another "
        "name with the references stored. Reports wall time, env steps/s (one joint transition "
        "of one game) and the split: submission calls, partners, engine and observations, store.",
    )
    ev.add_argument(
        "--episodes",
        type=int,
        help="episodes per partner, layout and seat (default: the evaluation's, 100)",
    )
    ev.add_argument("--workers", type=int, help="worker processes (default: the evaluation's)")
    ev.add_argument(
        "--isolation",
        default="auto",
        metavar="LEVEL",
        help="the submission's isolation level, as in evaluate (default: auto)",
    )
    output.add_json_option(ev, "the figures")
    ev.add_argument(
        "--bundled",
        type=Path,
        metavar="PATH",
        help="results file to copy the reference runs from, in place of the bundled "
        "leaderboard/results.sqlite (e.g. one that `ahtbench evaluate ... --db PATH` wrote)",
    )
    add_against_options(
        ev,
        "the wall seconds and env steps/s of both evaluations (first, references stored), each "
        "side run with the options given here (1b627a4's bench evaluate knows --episodes, "
        "--workers, --isolation and --bundled)",
    )
    ev.set_defaults(run=run_evaluate, parser=ev)


def add_against_options(parser: argparse.ArgumentParser, compared: str) -> None:
    parser.add_argument(
        "--against",
        metavar="REV",
        help="also time git revision REV's code (a sha, tag or branch of this checkout) in the "
        "same run, interleaved with ours, and report both and their ratio: REV is extracted "
        "once into the cache and runs the same command in a subprocess of this Python with "
        "PYTHONPATH on its tree; our side runs the same way. Compares "
        + compared
        + ", which REV must know too; --json writes both sides' figures",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=2,
        help="with --against: runs of each side, in alternating order (ours first, then REV "
        "first, ...), compared by their medians (default: 2)",
    )


def run_env(args: argparse.Namespace) -> int:
    from ahtbench.errors import UserError

    if args.batch < 1 or args.steps < 1:
        raise UserError("--batch and --steps must be positive")
    layout = get_layout(args.layout)
    console = output.report_console(args.json)
    with console.status(f"stepping {args.batch} games of {layout.name} for {args.steps} steps"):
        ours = bench.bench_env(layout, args.batch, args.steps, args.seed)
    result = dict(ours)
    rows = [ours]
    if args.jaxmarl:
        for auto_reset in (True, False):
            with console.status("timing JaxMARL (compiling first)"):
                rows.append(
                    bench.bench_jaxmarl_env(
                        layout, args.batch, args.steps, args.seed, auto_reset=auto_reset
                    )
                )
        # Compare with JaxMARL's faster variant, to be conservative.
        fastest = max(r["env_steps_per_s"] for r in rows[1:])
        result["jaxmarl"] = rows[1:]
        result["jaxmarl_env_steps_per_s"] = fastest
        result["speedup_vs_jaxmarl"] = ours["env_steps_per_s"] / fastest
    result["machine"] = (
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    table = Table(
        title=f"{layout.name}, B={args.batch}, {args.steps} steps, observations every step"
    )
    for col in ("engine", "env steps/s", "seconds"):
        table.add_column(col, justify="right")
    for row in rows:
        table.add_row(row["engine"], f"{row['env_steps_per_s']:,.0f}", f"{row['seconds']:.2f}")
    console.print(table)
    if "speedup_vs_jaxmarl" in result:
        console.print(
            f"speed-up over JaxMARL's faster variant: {result['speedup_vs_jaxmarl']:.2f}x"
        )
    if args.json:
        output.write_json(args.json, result)
    return 0


# PPOConfig fields a recipe may change (`train.entries.Recipe.changes`), each with its valid range.
RECIPE_FIELDS = {
    "lr": (0.0, 1.0),
    "gamma": (0.0, 1.0),
    "gae_lambda": (0.0, 1.0),
    "clip": (0.0, 10.0),
    "ent_coef": (0.0, 10.0),
    "vf_coef": (0.0, 10.0),
    "max_grad_norm": (0.0, 1e6),
    "shaped_reward_fraction": (0.0, 1.0),
}


def recipe_changes(items: list[str]) -> dict[str, float]:
    """``FIELD=VALUE`` words as PPOConfig changes.

    Raises:
        UserError: an unknown field, or a value that is not a number in its range (the lower
            bound excluded).
    """
    from ahtbench.errors import UserError

    changes = {}
    for item in items:
        field, _, text = item.partition("=")
        field = field.strip()
        if field not in RECIPE_FIELDS:
            raise UserError(f"--set {item!r}: choose a field from {', '.join(RECIPE_FIELDS)}")
        lo, hi = RECIPE_FIELDS[field]
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not lo < value <= hi:
            raise UserError(f"--set {field} needs a number in ({lo:g}, {hi:g}], got {text!r}")
        changes[field] = value
    return changes


def run_train(args: argparse.Namespace) -> int:
    import torch

    from ahtbench.errors import UserError
    from ahtbench.train.population import SELF_PLAY_EVAL_GAMES, SELF_PLAY_EVAL_SEED
    from ahtbench.train.ppo import PPOConfig

    shape = {
        name: getattr(args, name) if getattr(args, name) is not None else getattr(PPOConfig, name)
        for name in ("games", "rollout_steps", "minibatches")
    }

    if min(args.steps, args.members, args.threads, *shape.values()) < 1:
        raise UserError(
            "--steps, --members, --threads, --games, --rollout-steps and --minibatches must be "
            "positive"
        )
    if shape["minibatches"] > 2 * shape["games"] * shape["rollout_steps"]:
        raise UserError("--minibatches is larger than the samples of one rollout")
    changes = recipe_changes(args.set)
    if args.against:
        return run_against(args, "train")
    torch.set_num_threads(args.threads)
    config = PPOConfig(
        # a classic layout by its canonical name; a grid file by its path, which the trainer reads
        layout=args.layout if Path(args.layout).is_file() else get_layout(args.layout).name,
        env_steps=args.steps,
        seed=args.seed,
        **shape,
        **changes,
    )
    console = output.report_console(args.json)
    with console.status(
        f"training self-play PPO for {config.updates} updates, then playing each of the "
        f"{args.members} agents with itself"
    ):
        figures = bench.bench_train(config, args.members, changes)
    figures["threads"] = args.threads
    console.print(
        f"{config.layout}: {figures['env_steps']:,} env steps in {figures['seconds']:.1f} s = "
        f"[bold]{figures['env_steps_per_s']:,.0f}[/] env-steps/s; last mean return "
        f"{figures['final_return']}"
    )
    console.print(
        f"with themselves ({SELF_PLAY_EVAL_GAMES} games, seed {SELF_PLAY_EVAL_SEED}): "
        + ", ".join(f"seed {k} {v:g}" for k, v in figures["self_play_returns"].items()),
        highlight=False,
    )
    if args.json:
        output.write_json(args.json, figures)
    return 0


_SPLIT_NAMES = {
    "submission": "submission calls",
    "partners": "partners",
    "engine": "engine and observations",
    "store": "store",
}


def run_evaluate(args: argparse.Namespace) -> int:
    import tempfile

    from ahtbench.errors import UserError

    if (args.episodes is not None and args.episodes < 1) or (
        args.workers is not None and args.workers < 1
    ):
        raise UserError("--episodes and --workers must be positive")
    if args.bundled is not None and not args.bundled.is_file():
        raise UserError(f"--bundled {args.bundled}: no such results file")
    if args.against:
        return run_against(args, "evaluate")
    console = output.report_console(args.json)
    with tempfile.TemporaryDirectory(prefix="ahtbench-bench-") as tmp:
        with console.status("evaluating the bundled MLP policy on all five layouts, twice"):
            figures = bench.bench_evaluate(
                Path(tmp) / "results.sqlite",
                episodes=args.episodes,
                workers=args.workers,
                isolation=args.isolation,
                bundled=args.bundled,
            )
    figures["machine"] = (
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    first, stored = figures["first"], figures["stored"]
    table = Table(
        title=f"bundled MLP, {stored['pairs']} pairs x 2 seats x {figures['episodes']} episodes, "
        f"{stored['workers']} worker(s), isolation {figures['isolation']}"
    )
    for col in ("evaluation", "wall s", "env steps/s"):
        table.add_column(col, justify="right")
    for name, row in (("first (fresh results file)", first), ("references stored", stored)):
        table.add_row(name, f"{row['wall_s']:.2f}", f"{row['env_steps_per_s']:,.0f}")
    console.print(table)
    split = Table(title="where the time went, references stored (seconds, all workers together)")
    for col in ("part", "seconds", "share"):
        split.add_column(col, justify="right")
    parts = dict(stored["split_s"]) | {"other": stored["other_s"]}
    total = sum(parts.values()) or 1.0
    for key, seconds in parts.items():
        label = _SPLIT_NAMES.get(key, "other (start-up, loading, summary)")
        split.add_row(label, f"{seconds:.2f}", f"{seconds / total:.0%}")
    console.print(split)
    if args.json:
        output.write_json(args.json, figures)
    return 0


def run_against(args: argparse.Namespace, kind: str) -> int:
    """`bench KIND --against REV`: both sides' figures, their medians and ratios."""
    from ahtbench.bench import against
    from ahtbench.errors import UserError

    if args.rounds < 1:
        raise UserError("--rounds must be positive")
    options = against.given_options(args.parser, args)
    console = output.report_console(args.json)
    with console.status(f"bench {kind} against {args.against}") as status:
        result = against.compare(
            kind, options, args.against, args.rounds, progress=lambda m: status.update(m)
        )
    result["machine"] = (
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    theirs = f"{args.against} ({result['sha'][:10]})"
    shown = " ".join(options) or "default options"
    table = Table(
        title=f"bench {kind} {shown}: ours vs {theirs}, {args.rounds} round(s) interleaved, medians"
    )
    for col in ("figure", "ours", args.against, "ours / " + args.against, "per round"):
        table.add_column(col, justify="right")
    for row in result["summary"].values():
        per_round = ", ".join(f"{r:.2f}" if r is not None else "-" for r in row["ratio_per_round"])
        ratio = f"{row['ratio']:.2f}x" if row["ratio"] is not None else "-"
        table.add_row(row["label"], _figure(row["ours"]), _figure(row["theirs"]), ratio, per_round)
    console.print(table)
    console.print(f"order: {', '.join(result['order'])}; {result['machine']}", highlight=False)
    if args.json:
        output.write_json(args.json, result)
    return 0


def _figure(value: float) -> str:
    return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.3g}"
