"""`ahtbench store`: check a results file's integrity and counts, back it up consistently, or
prune what no table shows."""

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
        help="check a results file (integrity, counts), back it up, or prune superseded rows",
        description="Look after a results file. check and backup only read it; all three are "
        "safe while evaluations write to it.",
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
    pr = sub.add_parser(
        "prune",
        help="delete submissions superseded by newer ones of the same name, then VACUUM",
        description="Delete the submissions that no table shows: those superseded by a newer "
        "submission of the same name and versions (a retrained or edited agent evaluated "
        "again), and train-fit runs evaluated again since. Other versions' newest rows, games "
        "with people, unfinished submissions and those an evaluation is working on are kept, "
        "so every table reads the same afterwards. Then the file is VACUUMed.",
    )
    pr.add_argument(
        "--db", default=DEFAULT_DB, metavar="PATH", help=f"results file (default: {DEFAULT_DB})"
    )
    pr.add_argument(
        "--dry-run", action="store_true", help="list what would be deleted; change nothing"
    )
    output.add_json_option(pr, "what was deleted")
    pr.set_defaults(run=run_prune)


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


def run_prune(args: argparse.Namespace) -> int:
    from ahtbench.leaderboard.prune import prune

    report = prune(args.db, dry_run=args.dry_run)
    out = output.report_console(args.json)
    verb = "would delete" if report.dry_run else "deleted"
    for line in report.submissions:
        out.print(f"{verb} submission {line}", highlight=False, markup=False)
    size = (
        ""
        if report.dry_run or not report.submissions
        else f"; {_size(report.size_before)} -> {_size(report.size_after)}"
    )
    out.print(
        f"{args.db}: {verb} {len(report.submissions)} superseded submissions "
        f"({report.runs} runs){size}",
        highlight=False,
        soft_wrap=True,
    )
    if args.json:
        fields = dataclasses.asdict(report)
        output.write_json(
            args.json,
            {**fields, "path": str(report.path), "submissions": list(report.submissions)},
        )
    return 0
