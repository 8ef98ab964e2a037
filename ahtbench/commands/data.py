"""`ahtbench data`: fetch the human-human games, replay them through the engine (`check`), and
write the games people played in `ahtbench serve` out as human data (`export-human`)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from rich.table import Table

from ahtbench.commands import output
from ahtbench.evaluate.config import DEFAULT_DB
from ahtbench.humans import data as humandata
from ahtbench.humans.replay import MISMATCH_KINDS, replay_all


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
    output.add_json_option(c, "the results")
    c.add_argument("--markdown", action="store_true", help="print a Markdown table instead")
    c.set_defaults(run=run_check)
    e = sub.add_parser(
        "export-human",
        help="write the games people played in `ahtbench serve` as human data",
        description="Write the complete games stored by `ahtbench serve` as JSON lines (one "
        "game per line: both players' actions, the person's time per key, every state) or in "
        "Carroll et al.'s trials format, a folder that `train-partners bc` trains on: "
        "AHTBENCH_DATA=OUT ahtbench train-partners bc --splits SPLIT --out DIR. Incomplete and "
        "failed games are never written.",
    )
    e.add_argument(
        "--format", choices=("jsonl", "carroll"), default="jsonl", help="(default: jsonl)"
    )
    e.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="PATH",
        help="the .jsonl file, or the folder for --format carroll",
    )
    e.add_argument("--db", default=DEFAULT_DB, metavar="PATH", help="the results file serve used")
    e.add_argument("--study", metavar="NAME", help="only this study's games (default: all)")
    e.add_argument(
        "--split",
        default="train",
        choices=("train", "test"),
        help="with --format carroll: the split the games become (train -> bc-train partners, "
        "test -> human-proxy partners; default: train)",
    )
    e.add_argument(
        "--include-short",
        action="store_true",
        help="also games shorter than 400 steps (serve --steps; tests and practice)",
    )
    e.set_defaults(run=run_export_human)


def run_fetch(args: argparse.Namespace) -> int:
    console = output.console()
    paths = humandata.fetch(log=lambda line: console.print(line, highlight=False), force=args.force)
    for split, path in paths.items():
        console.print(
            f"{split}: {path} (content sha256 {humandata.content_sha256(split)})", highlight=False
        )
    return 0


def run_check(args: argparse.Namespace) -> int:
    from ahtbench.commands.report_bc import markdown_table

    results = replay_all()
    columns = (
        "split",
        "layout",
        "transitions",
        "exact",
        "agreement",
        *MISMATCH_KINDS,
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
            *(str(r.kinds[k]) for k in MISMATCH_KINDS),
            str(r.lagged),
            str(r.cook_clipped),
        ]
        for r in results
    ]
    if args.json:
        out = [{**dataclasses.asdict(r), "agreement": r.agreement} for r in results]
        output.write_json(args.json, out)
    if args.markdown:
        print(markdown_table(columns, rows), file=output.report_file(args.json))
        return 0
    table = Table(
        title="Replay of the human games through ahtbench's engine (mismatching "
        "transitions by what differs)"
    )
    for col in columns:
        table.add_column(col, justify="left" if col in ("split", "layout") else "right")
    for row in rows:
        table.add_row(*row)
    output.report_console(args.json).print(table)
    return 0


def run_export_human(args: argparse.Namespace) -> int:
    from ahtbench.humans import export

    if args.format == "jsonl":
        n = export.export_jsonl(args.db, args.out, args.study, args.include_short)
        print(f"{n} games -> {args.out}")
        return 0
    n, npz = export.export_carroll(args.db, args.out, args.split, args.study, args.include_short)
    print(
        f"{n} games -> {npz.parent} (Carroll et al.'s trials format and the project format); "
        f"train BC partners on them: AHTBENCH_DATA={args.out} ahtbench train-partners bc "
        f"--splits {args.split} --out DIR"
    )
    return 0
