"""`ahtbench store`: check a results file's integrity and counts, or back it up consistently."""

from __future__ import annotations

import argparse
import dataclasses

from rich.console import Console

from ahtbench.commands import output
from ahtbench.evaluate.config import DEFAULT_DB
from ahtbench.store.maintenance import StoreReport, backup, check


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "store",
        help="check a results file (integrity, counts) or back it up",
        description="Look after a results file. Both actions only read it and are safe while "
        "evaluations write to it.",
    )
    sub = p.add_subparsers(dest="store_command", metavar="ACTION", required=True)
    ck = sub.add_parser(
        "check",
        help="SQLite integrity and foreign-key checks, then row counts",
        description="Run SQLite's integrity_check and foreign_key_check on the results file "
        "(read-only, never migrated) and print its schema version and row counts. Exit 0 when "
        "healthy, 1 when the checks found problems (listed), 2 when it cannot be opened.",
    )
    ck.add_argument(
        "--db", default=DEFAULT_DB, metavar="PATH", help=f"results file (default: {DEFAULT_DB})"
    )
    output.add_json_option(ck, "the counts and problems")
    ck.set_defaults(run=run_check)
    bk = sub.add_parser(
        "backup",
        help="a consistent copy through SQLite's backup API",
        description="Copy the results file to OUT through SQLite's online backup API: a "
        "consistent snapshot even while evaluations write. OUT must not exist; the copy is "
        "checked before it appears under that name.",
    )
    bk.add_argument("out", metavar="OUT", help="the new file to write")
    bk.add_argument(
        "--db",
        default=DEFAULT_DB,
        metavar="PATH",
        help=f"results file to copy (default: {DEFAULT_DB})",
    )
    bk.set_defaults(run=run_backup)


def _size(n_bytes: int) -> str:
    return f"{n_bytes / 1e6:.1f} MB" if n_bytes >= 1e6 else f"{n_bytes / 1e3:.0f} kB"


def _print_report(report: StoreReport, console: Console) -> None:
    console.print(
        f"{report.path}: schema version {report.schema_version}, "
        f"{_size(report.size_bytes)}; {report.submissions} submissions "
        f"({report.references} references), {report.runs_done} runs done, "
        f"{report.runs_failed} failed, {report.episodes} episodes, "
        f"{report.claims} open claims",
        highlight=False,
        soft_wrap=True,
    )


def run_check(args: argparse.Namespace) -> int:
    report = check(args.db)
    out = output.report_console(args.json)
    _print_report(report, out)
    if args.json:
        fields = dataclasses.asdict(report)
        output.write_json(
            args.json, {**fields, "path": str(report.path), "problems": list(report.problems)}
        )
    if report.ok:
        out.print("integrity: ok", highlight=False)
        return 0
    for problem in report.problems:
        out.print(f"problem: {problem}", highlight=False, markup=False)
    return 1


def run_backup(args: argparse.Namespace) -> int:
    report = backup(args.db, args.out)
    out = output.console()
    out.print(f"backed up {args.db} to {args.out} (integrity ok)", highlight=False)
    _print_report(report, out)
    return 0
