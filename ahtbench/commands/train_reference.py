"""`ahtbench train-reference`: rebuild reference entries SP, BR(N), BR(H_speed), BR(H_gamma)."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table

from ahtbench.backends import add_backend_arguments, backend_from_args
from ahtbench.commands import output
from ahtbench.commands.options import add_list_option, split_list
from ahtbench.commands.progress import training_progress
from ahtbench.errors import UserError
from ahtbench.kitchens import registry as kitchens
from ahtbench.overcooked.layouts import LAYOUTS


def register(subparsers) -> None:
    from ahtbench.train.entries import BUDGETS, ENTRIES, TRAINING_SEEDS

    p = subparsers.add_parser(
        "train-reference",
        help="train the reference entries with the included PPO trainer",
        description="Train what the chosen reference entries need: a self-play population (one "
        "batched run; existing agents are reused), then each entry. Entries: "
        + ", ".join(f"{k} = {e.label}" for k, e in ENTRIES.items())
        + ". An entry whose checkpoint exists is kept, so an interrupted run resumes.",
    )
    add_list_option(
        p,
        "--layouts",
        default=["cramped_room"],
        metavar="LAYOUT",
        help=f"layouts (default: cramped_room; all: {','.join(LAYOUTS)}), or grid files of "
        "custom kitchens, trained into <out>/<stem>_<hash8> (docs/kitchens.md)",
    )
    add_list_option(
        p,
        "--entries",
        default=list(ENTRIES),
        metavar="ENTRY",
        help=f"entries (default: {','.join(ENTRIES)})",
    )
    p.add_argument(
        "--budget",
        default="smoke",
        choices=list(BUDGETS),
        help="env steps per agent: smoke (seconds, for CI), standard (about 20 min a layout), "
        "full (trained to convergence, with per-layout recipes; about 80 min a layout); "
        "see --plan (default: smoke)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("agents/reference"),
        help="where entries go (default: agents/reference)",
    )
    p.add_argument(
        "--held-out-partners",
        type=Path,
        metavar="DIR",
        help="also train the held-out self-play partners into DIR and register them "
        "in partners/self-play.json (maintainers: partners/self-play)",
    )
    p.add_argument(
        "--seeds",
        default=",".join(map(str, TRAINING_SEEDS)),
        metavar="K,L",
        help="training seeds of every entry (default: all three, "
        f"{','.join(map(str, TRAINING_SEEDS))}); seed 0 is <key>.pt, the others <key>-seed<k>.pt",
    )
    p.add_argument(
        "--plan",
        action="store_true",
        help="print what would be trained, its env steps and the estimated time, and exit",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="layouts trained at once, one process each (default: 1)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=2,
        help="torch threads in all, shared by the workers (default: 2)",
    )
    add_backend_arguments(p)
    output.add_json_option(p, "the trained checkpoints (with --plan: the plan)")
    p.set_defaults(run=run)


def _seeds(text: str) -> list[int]:
    from ahtbench.train.entries import TRAINING_SEEDS

    try:
        seeds = sorted({int(k) for k in text.replace(",", " ").split()})
    except ValueError:
        seeds = []
    if not seeds or set(seeds) - set(TRAINING_SEEDS):
        raise UserError(
            f"training seeds must be among {', '.join(map(str, TRAINING_SEEDS))}; got {text!r}"
        )
    return seeds


def run(args: argparse.Namespace) -> int:
    import torch

    from ahtbench.backends.training import train_reference
    from ahtbench.train.entries import BUDGETS, ENTRIES
    from ahtbench.train.plan import plan

    keys = args.entries
    if not keys:
        raise UserError("--entries is empty")
    unknown = [k for k in keys if k not in ENTRIES]
    if unknown:
        raise UserError(f"unknown entry {unknown[0]!r}: choose from {', '.join(ENTRIES)}")
    if args.workers < 1 or args.threads < 1:
        raise UserError("--workers and --threads must be at least 1")
    seeds = _seeds(args.seeds)
    layouts = [layout.name for layout in kitchens.resolve_all(split_list(args.layouts))]
    custom = [name for name in layouts if kitchens.is_custom(name)]
    if custom and args.held_out_partners is not None:
        raise UserError(
            f"--held-out-partners trains the classic held-out set; a custom kitchen's "
            f"({custom[0]}) is trained by `ahtbench evaluate --layouts FILE`"
        )
    console = output.report_console(args.json)
    if args.plan:
        runs = plan(layouts, keys, BUDGETS[args.budget], args.out, args.held_out_partners, seeds)
        _print_plan(console, runs, args.budget)
        if args.json:
            output.write_json(args.json, runs)
        return 0
    torch.set_num_threads(args.threads)
    with training_progress(console) as progress:
        rows = train_reference(
            layouts,
            keys,
            BUDGETS[args.budget],
            args.out,
            held_out_dir=args.held_out_partners,
            progress=progress,
            workers=args.workers,
            # with --backend ray: the threads (and reserved CPUs) of every task
            threads=max(1, args.threads // args.workers),
            training_seeds=seeds,
            backend=backend_from_args(args),
        )
    table = Table(title=f"reference entries ({args.budget} budget)")
    for col in ("layout", "entry", "seed", "checkpoint", "env steps", "wall time"):
        table.add_column(col)
    for r in rows:
        wall = f"{r['wall_time_s']:.0f} s" if r["wall_time_s"] is not None else "-"
        table.add_row(
            r["layout"],
            r["label"],
            str(r["training_seed"]),
            r["path"],
            f"{r['env_steps']:,}",
            wall,
        )
    console.print(table)
    if args.json:
        output.write_json(args.json, rows)
    return 0


def _print_plan(console: Console, rows: list[dict], budget: str) -> None:
    table = Table(title=f"train-reference plan ({budget} budget, estimates for 2 cores)")
    for col in ("layout", "run", "env steps", "status", "estimate"):
        table.add_column(col)
    for r in rows:
        status = "done" if r["done"] else "to train"
        table.add_row(
            r["layout"], r["run"], f"{r['env_steps']:,}", status, _duration(r["estimate_s"])
        )
    console.print(table)
    todo = [r for r in rows if not r["done"]]
    total_steps = sum(r["env_steps"] for r in todo)
    total_s = sum(r["estimate_s"] for r in todo)
    console.print(
        f"{len(todo)} of {len(rows)} runs to train: {total_steps:,} env steps, "
        f"about {_duration(total_s)} on 2 cores",
        highlight=False,
    )


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
