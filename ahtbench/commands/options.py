"""Options shared by several commands.

One way to pass lists on the command line: every list option (``--layouts``, ``--entries``,
``--categories``, ``--allow-path``) takes space-separated values, comma-separated ones, or a mix:
``--layouts cramped_room forced_coordination`` and ``--layouts cramped_room,forced_coordination``
are the same. `parse_layouts` turns such a list into classic layout names; `add_agent_seed_option`
is the one ``--agent-seed`` of the commands that play several players (`evaluate` has it from
`EvalConfig`, with the same help).

One set of sandbox limits for every command that runs a submission (`add_sandbox_options`):
``--memory-limit``, ``--disk-limit``, ``--proc-limit`` and ``--allow-path`` mean the same in
evaluate, play and serve.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Sequence

from ahtbench.errors import UserError
from ahtbench.overcooked.layouts import ALIASES, LAYOUTS
from ahtbench.submission import AGENT_SEED_HELP

LIST_HELP = "space- or comma-separated"


def split_list(values: str | Iterable[str]) -> list[str]:
    """The items of one or more command-line words, split at commas, blanks dropped.

    >>> split_list(["a,b", "c", ""])
    ['a', 'b', 'c']
    """
    words = [values] if isinstance(values, str) else list(values)
    return [item.strip() for word in words for item in word.split(",") if item.strip()]


class ListAction(argparse.Action):
    """Stores `split_list` of the option's words (an empty list is an error)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        items = split_list(values)
        if not items:
            parser.error(f"{option_string} needs at least one value")
        setattr(namespace, self.dest, items)


def add_list_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    flag: str,
    *,
    metavar: str,
    help: str,
    default: Sequence[str] | None = None,
    **kwargs,
) -> argparse.Action:
    """Add a list option that takes `a b`, `a,b` or a mix; its value is a list (or `default`).

    Args:
        help: what the option does; the accepted syntax is added to it.
    """
    return parser.add_argument(
        flag,
        nargs="+",
        action=ListAction,
        metavar=metavar,
        default=list(default) if default is not None else None,
        help=f"{help}; {LIST_HELP}",
        **kwargs,
    )


def add_allow_path_option(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--allow-path DIR``: folders besides the agent's own that its declared files may lie in."""
    from ahtbench.sandbox.limits import ALLOW_PATH_HELP

    add_list_option(
        parser, "--allow-path", metavar="DIR", default=(), dest="allow_path", help=ALLOW_PATH_HELP
    )


def add_sandbox_options(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--memory-limit``, ``--disk-limit``, ``--proc-limit`` and ``--allow-path``, as `ahtbench
    evaluate` has them; `sandbox_limits` reads them back."""
    from ahtbench.sandbox.limits import (
        DISK_LIMIT_HELP,
        MEMORY_LIMIT_HELP,
        PROC_LIMIT_HELP,
        Limits,
    )

    for flag, default, metavar, text in (
        ("--memory-limit", Limits.memory_mb, "MIB", MEMORY_LIMIT_HELP),
        ("--disk-limit", Limits.disk_mb, "MIB", DISK_LIMIT_HELP),
        ("--proc-limit", Limits.max_processes, "N", PROC_LIMIT_HELP),
    ):
        parser.add_argument(
            flag, type=int, default=default, metavar=metavar, help=f"{text} (default: {default})"
        )
    add_allow_path_option(parser)


def sandbox_limits(args: argparse.Namespace) -> dict:
    """The `Limits` fields that `add_sandbox_options` set, as keyword arguments."""
    return {
        "memory_mb": args.memory_limit,
        "disk_mb": args.disk_limit,
        "max_processes": args.proc_limit,
        "allowed_paths": tuple(args.allow_path),
    }


def parse_layouts(text: str | Sequence[str], why: str = "human data exists for") -> list[str]:
    """Classic layout names (aliases allowed) from a list option's value or a comma-separated
    text; `why` says why only those."""
    names = [ALIASES.get(n, n) for n in split_list(text)]
    unknown = [n for n in names if n not in LAYOUTS]
    if unknown or not names:
        raise UserError(
            f"unknown layout {unknown[0] if unknown else text!r} for --layouts: "
            f"{why} {', '.join(LAYOUTS)}"
        )
    return names


def add_agent_seed_option(parser: argparse.ArgumentParser) -> argparse.Action:
    """``--agent-seed K`` for a command whose players may be agent files: passed to each agent
    .py file among them (checkpoints, partners and built-ins have no seeds to choose)."""
    return parser.add_argument(
        "--agent-seed",
        type=int,
        default=None,
        metavar="K",
        help=f"{AGENT_SEED_HELP}; passed to every agent .py file among the players",
    )
