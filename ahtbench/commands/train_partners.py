"""`ahtbench train-partners`: rebuild bundled partners; `bc` retrains the behaviour-cloned ones."""

from __future__ import annotations

import argparse
from pathlib import Path

from ahtbench.commands import output
from ahtbench.commands.options import add_list_option, parse_layouts
from ahtbench.errors import UserError
from ahtbench.overcooked.layouts import LAYOUTS


def register(subparsers) -> None:
    from ahtbench.train.entries import BUDGETS

    p = subparsers.add_parser(
        "train-partners",
        help="retrain bundled partners (bc: behaviour cloning on human data)",
        description="Retrain bundled partners from scratch with their recorded seeds.",
    )
    sub = p.add_subparsers(dest="partner_kind", metavar="KIND", required=True)
    b = sub.add_parser(
        "bc",
        help="bc-train/<layout>-v1 (train split) and human-proxy/<layout>-v1 (test split)",
        description="Train the BC partners on the human data (run `ahtbench data fetch` first): "
        "bc-train/<layout>-v1 on the train split, human-proxy/<layout>-v1 on the test split. "
        "With the recorded seeds this reproduces the bundled checkpoints in partners/bc/.",
    )
    add_list_option(
        b,
        "--layouts",
        default=list(LAYOUTS),
        metavar="LAYOUT",
        help="layouts (default: all five classic layouts)",
    )
    b.add_argument(
        "--splits",
        default="train,test",
        metavar="S,T",
        help="human data splits to train on: train -> bc-train, test -> human-proxy "
        "(default: both)",
    )
    b.add_argument(
        "--out", type=Path, metavar="DIR", help="write here instead of the bundled partners/bc/"
    )
    b.add_argument(
        "--keep-joint-waits",
        action="store_true",
        help="also train on the frames in which both players stayed (an ablation; use with --out)",
    )
    output.add_json_option(b, "the trained partners' manifests")
    b.set_defaults(run=run_bc)

    sp = sub.add_parser(
        "self-play",
        help="the held-out self-play partners sp-s1000, sp-s1001 (PPO, seeds no trainer sees)",
        description="Train the held-out self-play partners (PPO self-play of the reserved seeds "
        "1000 and 1001) at a training budget's recipe, and register them in "
        "partners/self-play.json with their sha256. Agents already trained with that recipe are "
        "kept, so an interrupted run resumes. New weights are a new partner set: bump "
        "PARTNER_SET_VERSION in ahtbench/partners.py.",
    )
    add_list_option(
        sp,
        "--layouts",
        default=list(LAYOUTS),
        metavar="LAYOUT",
        help="layouts (default: all five classic layouts)",
    )
    sp.add_argument(
        "--budget",
        default="full",
        choices=list(BUDGETS),
        help="the recipe, as in train-reference (default: full, the converged one)",
    )
    sp.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="write DIR/<layout>/sp-s<seed>.pt and DIR/self-play.json instead of the bundled "
        "partners/self-play/ and partners/self-play.json",
    )
    sp.add_argument("--threads", type=int, default=2, help="torch threads (default: 2)")
    output.add_json_option(sp, "the registered partners' specs")
    sp.set_defaults(run=run_self_play)


def run_bc(args: argparse.Namespace) -> int:
    from ahtbench.train import bc

    splits = [s.strip() for s in args.splits.split(",") if s.strip()]
    if not splits or any(s not in bc.KINDS for s in splits):
        raise UserError(f"--splits takes train and/or test, got {args.splits!r}")
    if args.keep_joint_waits and args.out is None:
        raise UserError(
            "--keep-joint-waits trains an ablation: give --out DIR so the bundled "
            "partners are not replaced"
        )
    config = bc.BCConfig(drop_joint_waits=not args.keep_joint_waits)
    console = output.report_console(args.json)
    manifests = []
    for layout in parse_layouts(args.layouts):
        for split in splits:
            m = bc.train_partner(layout, split, config=config, out_dir=args.out)
            manifests.append(m)
            console.print(
                f"{m['id']}: {m['epochs']} epochs (best {m['best_epoch']}), validation accuracy "
                f"{m['val_accuracy']:.3f}, cross-entropy {m['val_cross_entropy']:.3f}, "
                f"{m['wall_time_s']:.0f} s, sha256 {m['file_sha256'][:12]}",
                highlight=False,
            )
    if args.json:
        output.write_json(args.json, manifests)
    return 0


def run_self_play(args: argparse.Namespace) -> int:
    import torch

    from ahtbench.commands.progress import training_progress
    from ahtbench.partners import SELF_PLAY_INDEX
    from ahtbench.train.entries import BUDGETS
    from ahtbench.train.population import train_held_out_partners

    if args.threads < 1:
        raise UserError("--threads must be at least 1")
    layouts = parse_layouts(args.layouts, why="self-play partners are trained on")
    torch.set_num_threads(args.threads)
    out = {}
    if args.out is not None:
        out = {"out_dir": args.out, "index_path": args.out / "self-play.json"}
    console = output.report_console(args.json)
    with training_progress(console) as progress:
        specs = train_held_out_partners(layouts, BUDGETS[args.budget], progress=progress, **out)
    index = out.get("index_path", SELF_PLAY_INDEX)
    for pid, spec in sorted(specs.items()):
        console.print(
            f"{pid}: {spec['asset']}, sha256 {spec['sha256'][:12]}", highlight=False, soft_wrap=True
        )
    console.print(f"registered in {index}", highlight=False)
    if args.json:
        output.write_json(args.json, {"index": index, "partners": specs})
    return 0
