"""The `ahtbench` command: parses arguments, hands each subcommand to its module, reports errors.

Each subcommand lives in `ahtbench/commands/<name>.py` and defines `register(subparsers)`, which
adds its parser and sets `run` to a function taking the parsed arguments and returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rich.markup import escape

from ahtbench import __version__
from ahtbench.commands.output import console
from ahtbench.errors import UserError

COMMAND_MODULES = (
    "ahtbench.commands.play",
    "ahtbench.commands.bench",
    "ahtbench.commands.evaluate",
    "ahtbench.commands.data",
    "ahtbench.commands.train_partners",
    "ahtbench.commands.report_bc",
    "ahtbench.commands.partners",
    "ahtbench.commands.train_reference",
    "ahtbench.commands.leaderboard",
    "ahtbench.commands.store",
    "ahtbench.commands.serve",
    "ahtbench.commands.import_agent",
    "ahtbench.commands.export",
    "ahtbench.commands.layouts",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ahtbench",
        description="Benchmark agents for ad hoc teamwork with human-like partners in Overcooked.",
    )
    parser.add_argument("--version", action="version", version=f"ahtbench {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except UserError as err:
        # escaped: a message may name an extra in brackets, e.g. 'ahtbench[ray]'
        console(stderr=True).print(
            f"[bold red]error:[/] {escape(str(err))}", highlight=False, soft_wrap=True
        )
        return 2
    except KeyboardInterrupt as err:  # a command may say what it kept
        said = f"; {escape(str(err))}" if str(err) else ""
        console(stderr=True).print(f"[yellow]interrupted[/]{said}", highlight=False, soft_wrap=True)
        return 130


if __name__ == "__main__":
    sys.exit(main())
