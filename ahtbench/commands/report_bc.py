"""`ahtbench report-bc`: how good the bundled BC partners are, next to Carroll et al. (2019)."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.table import Table

from ahtbench.commands import output
from ahtbench.commands.options import add_list_option, parse_layouts
from ahtbench.overcooked.layouts import LAYOUTS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report-bc",
        help="quality of the BC partners: held-out accuracy, returns vs the paper",
        description="Per layout: held-out action accuracy and cross-entropy of the BC partners, "
        "BC self-play, BC(train) + H_proxy(test) over both seat orders with 95%% intervals, "
        "next to Carroll et al. (2019)'s published BC + H_proxy returns.",
    )
    output.add_json_option(p, "the report")
    add_list_option(
        p, "--layouts", default=list(LAYOUTS), metavar="LAYOUT", help="layouts (default: all five)"
    )
    p.add_argument(
        "--episodes", type=int, default=100, help="episodes per seat order (default: 100)"
    )
    p.add_argument("--seed", type=int, default=0, help="game seed base (default: 0)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table instead")
    p.add_argument(
        "--partner-dir",
        type=Path,
        metavar="DIR",
        help="report on checkpoints here (from `train-partners bc --out DIR`) "
        "instead of the bundled partners/bc/",
    )
    p.set_defaults(run=run)


def _ci(d: dict) -> str:
    lo, hi = d["ci95"]
    return f"{d['mean']:.1f} [{lo:.1f}, {hi:.1f}]"


def run(args: argparse.Namespace) -> int:
    from ahtbench.train import bc

    reports = [
        bc.quality_report(layout, args.episodes, args.seed, args.partner_dir)
        for layout in parse_layouts(args.layouts)
    ]
    columns = (
        "layout",
        "held-out acc all / acting",
        "held-out CE all / acting",
        "BC self-play",
        "BC+H_proxy pooled",
        "BC seat 0 / seat 1",
        "no anti-stuck",
        "human-human test",
        "paper (2 orders)",
        "within ±30%",
    )
    rows = [_row(r) for r in reports]
    if args.json:
        output.write_json(args.json, reports)
    if args.markdown:
        print(markdown_table(columns, rows), file=output.report_file(args.json))
        return 0
    table = Table(
        title=f"BC partners ({args.episodes} episodes per seat order, 95% CI; held-out "
        "= bc-train on the human test split, acting = frames in which a player did "
        "not stay; paper = Carroll et al. 2019, their numbers)"
    )
    for col in columns:
        table.add_column(col, justify="left" if col == "layout" else "right")
    for row in rows:
        table.add_row(*row)
    output.report_console(args.json).print(table)
    return 0


def _row(r: dict) -> list[str]:
    held, acting = r["bc-train_on_test"]["all_frames"], r["bc-train_on_test"]["acting_frames"]
    h = r["bc_hproxy"]
    paper = r["paper_carroll_2019"]["bc_hproxy_seat_orders"]
    return [
        r["layout"],
        f"{held['accuracy']:.3f} / {acting['accuracy']:.3f}",
        f"{held['cross_entropy']:.3f} / {acting['cross_entropy']:.3f}",
        _ci(r["bc_self_play"]),
        _ci(h["pooled"]),
        f"{h['bc_seat0']['mean']:.1f} / {h['bc_seat1']['mean']:.1f}",
        f"{r['bc_hproxy_without_antistuck']['mean']:.1f}",
        f"{r['human_human_test_per_400_steps']:.1f}",
        f"{paper[0]:g} / {paper[1]:g}",
        "yes" if r["within_band"] else "no",
    ]


def markdown_table(columns, rows) -> str:
    """A GitHub Markdown table (layout column left-aligned, the rest right-aligned)."""
    lines = [
        "| " + " | ".join(columns) + " |",
        "| " + " | ".join(":---" if i == 0 else "---:" for i in range(len(columns))) + " |",
    ]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)
