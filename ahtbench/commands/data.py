"""`ahtbench data`: fetch the human-human games and replay them through the engine (`check`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from ahtbench import humandata


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "data",
        help="the Carroll et al. (2019) human-human games: fetch, check",
        description="Download, verify and convert the human-human Overcooked games of Carroll et "
        "al. (2019), cached in $AHTBENCH_DATA or ~/.cache/ahtbench.",
    )
    sub = p.add_subparsers(dest="data_command", metavar="SUBCOMMAND", required=True)
    f = sub.add_parser(
        "fetch",
        help=f"download {humandata.PACKAGE}'s sdist with pip, extract "
        "and verify the two pickles, convert them",
        description="Download the overcooked-ai 1.1.0 source distribution with "
        "pip (it is not installed), extract clean_{train,test}_trials.pickle, "
        "check their sha256 and convert them into the project format.",
    )
    f.add_argument("--force", action="store_true", help="convert again even if converted")
    f.set_defaults(run=run_fetch)
    c = sub.add_parser(
        "check",
        help="replay every recorded transition through the engine",
        description="Step every recorded state with its recorded joint action "
        "and compare with the recorded next state, per layout and split.",
    )
    c.add_argument("--json", type=Path, metavar="PATH", help="also write the results as JSON")
    c.add_argument("--markdown", action="store_true", help="print a Markdown table instead")
    c.set_defaults(run=run_check)


def run_fetch(args: argparse.Namespace) -> int:
    console = Console()
    paths = humandata.fetch(log=lambda line: console.print(line, highlight=False), force=args.force)
    for split, path in paths.items():
        console.print(
            f"{split}: {path} (content sha256 {humandata.content_sha256(split)})", highlight=False
        )
    return 0


def run_check(args: argparse.Namespace) -> int:
    from ahtbench.commands.report_bc import markdown_table

    results = humandata.replay_all()
    columns = (
        "split",
        "layout",
        "transitions",
        "exact",
        "agreement",
        *humandata.MISMATCH_KINDS,
        "lagged",
        "cook clipped",
    )
    rows = [
        [
            r.split,
            r.layout,
            str(r.n_transitions),
            str(r.n_exact),
            f"{100 * r.agreement:.2f}%",
            *(str(r.kinds[k]) for k in humandata.MISMATCH_KINDS),
            str(r.lagged),
            str(r.cook_clipped),
        ]
        for r in results
    ]
    if args.json:
        out = [{**dataclasses.asdict(r), "agreement": r.agreement} for r in results]
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    if args.markdown:
        print(markdown_table(columns, rows))
        return 0
    table = Table(
        title="Replay of the human games through ahtbench's engine (mismatching "
        "transitions by what differs)"
    )
    for col in columns:
        table.add_column(col, justify="left" if col in ("split", "layout") else "right")
    for row in rows:
        table.add_row(*row)
    console = Console()
    if not console.is_terminal:
        console = Console(width=160)
    console.print(table)
    return 0
