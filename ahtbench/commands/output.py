"""How commands print what they report: rich consoles that never fold a number off a terminal, and
the one ``--json PATH`` option every command that reports figures takes.

In a terminal, tables fit its width. Anywhere else (a pipe, a log file, CI) no width is known and
rich would fall back to 80 columns, folding CIs into ``28.2–108…`` and partner ids over several
lines; there each table is drawn at the width its content needs instead, and text is not wrapped.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TextIO

from rich.console import Console

# Off a terminal: wider than any table ahtbench draws, so a table's own content sets its width
# (tables are never expanded to the console's width, so nothing is padded to this).
UNBOUNDED_WIDTH = 1_000_000

STDOUT = "-"


def console(*, stderr: bool = False) -> Console:
    """A console on stdout (or stderr): the terminal's width in a terminal, unbounded elsewhere."""
    at_terminal = Console(stderr=stderr)
    if at_terminal.is_terminal:
        return at_terminal
    return Console(stderr=stderr, width=UNBOUNDED_WIDTH, soft_wrap=True)


def add_json_option(parser: argparse.ArgumentParser, what: str) -> None:
    """``--json PATH``: also write ``what`` as JSON; ``-``: to stdout, the tables to stderr."""
    parser.add_argument(
        "--json",
        metavar="PATH",
        help=f"also write {what} as JSON to PATH; with '-', the JSON goes to standard output "
        "and the tables to standard error",
    )


def json_to_stdout(json_path: str | Path | None) -> bool:
    """Whether ``--json -`` takes stdout (what a command prints for people then goes to stderr)."""
    return json_path is not None and str(json_path) == STDOUT


def report_console(json_path: str | Path | None) -> Console:
    """Where a command's tables go: stdout, or stderr when ``--json -`` takes stdout."""
    return console(stderr=json_to_stdout(json_path))


def report_file(json_path: str | Path | None) -> TextIO:
    """The stream for plain-text tables (``--markdown``): stdout, or stderr under ``--json -``."""
    return sys.stderr if json_to_stdout(json_path) else sys.stdout


def write_json(path: str | Path, payload) -> None:
    """Write ``payload`` as indented JSON to ``path`` (its folder made), or to stdout for ``-``."""
    text = json.dumps(payload, indent=2, default=_path_as_text) + "\n"
    if str(path) == STDOUT:
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _path_as_text(value):
    """JSON has no paths: a `Path` (as in manifests and plans) is written as its text."""
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serializable")
