"""`ahtbench layouts generate|check`: random kitchens on demand; is a kitchen playable."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console

from ahtbench.commands import output
from ahtbench.errors import UserError
from ahtbench.kitchens import GENERATOR_VERSION, check, generate, parse_size
from ahtbench.overcooked.layouts import get_layout


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "layouts",
        help="generate a random kitchen, or check whether a kitchen is playable",
        description="Kitchens beyond the classic five: every command that plays takes a grid "
        "file (plain text or an overcooked_ai .layout). See docs/kitchens.md.",
    )
    sub = p.add_subparsers(dest="layouts_command", metavar="ACTION", required=True)
    gen = sub.add_parser(
        "generate",
        help="write a random valid kitchen",
        description="Draw a random kitchen of the given size that passes `ahtbench layouts "
        f"check`. The same seed and size give the same kitchen (generator version "
        f"{GENERATOR_VERSION}).",
    )
    gen.add_argument("--seed", type=int, required=True, metavar="N", help="random seed (>= 0)")
    gen.add_argument(
        "--size", required=True, metavar="HxW", help="rows x columns, e.g. 5x7 (each 4 to 24)"
    )
    gen.add_argument(
        "--out", metavar="FILE", help="write the grid here (default: print it to stdout)"
    )
    gen.set_defaults(run=run_generate)
    ck = sub.add_parser(
        "check",
        help="is a kitchen playable, and what does it offer",
        description="Parse a kitchen and check that both cooks can get at an onion, a dish, a "
        "pot and a serving spot (directly, or through the other cook across a counter). Print "
        "the length of the shortest solo delivery and whether the kitchen forces the two cooks "
        "to pass items. Exit 0 when playable, 2 with one line naming the problem otherwise.",
    )
    ck.add_argument("layout", metavar="FILE", help="grid file, or a classic layout's name")
    output.add_json_option(ck, "the report")
    ck.set_defaults(run=run_check)


def run_generate(args: argparse.Namespace) -> int:
    height, width = parse_size(args.size)
    name = Path(args.out).stem if args.out else None
    layout = generate(args.seed, height, width, name=name)
    text = layout.grid + "\n"
    if args.out:
        out = Path(args.out)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(text)
        except OSError as err:
            raise UserError(f"cannot write {str(out)!r}: {err.strerror}") from None
        Console(stderr=True).print(check(layout).summary(), highlight=False, soft_wrap=True)
    else:
        print(text, end="")
    return 0


def run_check(args: argparse.Namespace) -> int:
    report = check(get_layout(args.layout))
    if args.json:
        output.write_json(
            args.json,
            {
                "layout": report.layout.name,
                "size": [report.layout.height, report.layout.width],
                "playable": report.playable,
                "problem": report.problem,
                "shared_floor": report.shared_floor,
                "handover_counters": report.handover_counters,
                "solo_delivery_steps": list(report.solo_steps),
                "shortest_solo_delivery": report.shortest_solo,
                "must_pass": report.playable and not report.solo,
            },
        )
    if not report.playable:
        raise UserError(f"kitchen {report.layout.name!r} is unplayable: {report.problem}")
    output.report_console(args.json).print(report.summary(), highlight=False, soft_wrap=True)
    return 0
