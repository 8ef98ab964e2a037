"""`ahtbench play`: one episode between two players, optionally drawn step by step."""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

from rich.live import Live

from ahtbench.agent import IdleAgent, RandomAgent
from ahtbench.commands import output
from ahtbench.commands.options import (
    add_agent_seed_option,
    add_sandbox_options,
    sandbox_limits,
)
from ahtbench.errors import UserError
from ahtbench.overcooked.render import render_rich
from ahtbench.rollout import play
from ahtbench.train.entries import BUDGETS

BUILTIN_PLAYERS = {"random": RandomAgent, "idle": IdleAgent}


def make_player(
    name: str,
    layout: str,
    stack: contextlib.ExitStack | None = None,
    limits=None,
    agent_seed: int | None = None,
):
    """A player by name: a built-in (random, idle), an agent .py file (given `agent_seed`, as
    make_agent(layout, seed=agent_seed)), checkpoint .pt or ONNX model .onnx (played in the
    evaluator's sandbox with `limits`, closed with `stack`), or a partner id (on a custom
    kitchen, one of its own set, as `ahtbench partners list --layout FILE` shows them)."""
    if name in BUILTIN_PLAYERS:
        return BUILTIN_PLAYERS[name](layout)
    if Path(name).suffix in (".py", ".pt", ".onnx") or Path(name).exists():
        from ahtbench.sandbox import Limits, Sandbox
        from ahtbench.submission import inspect_submission

        seed = agent_seed if Path(name).suffix == ".py" else None
        sandbox = Sandbox(inspect_submission(name, seed), limits or Limits())
        if stack is not None:
            stack.enter_context(sandbox)
        sandbox.load(layout)  # a checkpoint of another layout fails here, in one line
        return sandbox.agent(layout)
    from ahtbench.kitchens import registry as kitchens

    if kitchens.is_custom(layout):
        return _kitchen_partner(name, layout)
    try:
        from ahtbench import partners
    except ImportError:
        partners = None
    if partners is not None and hasattr(partners, "build"):
        spec = partners.get_spec(name)  # an unknown id fails here, in one line
        if spec.layout != layout:
            same = f"{name.split('/')[0]}/{layout}-v1"
            hint = (
                f"use {same}"
                if same in partners.PARTNERS
                else f"partners exist for the classic layouts only (--layout {spec.layout})"
            )
            raise UserError(f"partner {name!r} plays on {spec.layout}, not on {layout}; {hint}")
        return partners.build(name)
    raise UserError(f"unknown player {name!r}: use one of {', '.join(BUILTIN_PLAYERS)}")


def _kitchen_partner(name: str, kitchen: str):
    """Partner `name` of the custom kitchen's set (with its self-play partners where trained)."""
    from ahtbench.evaluate.partner_set import PartnerSet
    from ahtbench.kitchens import partner_set as kitchen_partners

    budgets = [b for b in BUDGETS if kitchen_partners.self_play_index(kitchen, b).is_file()]
    chosen = PartnerSet(kitchen_partners.registry_name(kitchen, budgets[-1] if budgets else None))
    if name not in chosen.specs:
        same = f"{name.split('/')[0]}/{kitchen}-v1"
        hint = f"use {same}" if same in chosen.specs else "`ahtbench partners list --layout FILE`"
        raise UserError(f"unknown partner {name!r} on kitchen {kitchen}: {hint}")
    return chosen.build(name)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "play",
        help="play one episode between two players and print the score",
        description="Play one 400-step episode between two players and print the score. "
        "Players: random, idle, a partner id from `ahtbench partners list`, or your own agent "
        ".py file, checkpoint .pt or ONNX model .onnx (run in the evaluator's sandbox), in "
        "either seat.",
    )
    p.add_argument(
        "--layout", default="cramped_room", help="layout name or grid file (default: cramped_room)"
    )
    p.add_argument(
        "--agents",
        default="random,random",
        metavar="A,B",
        help="player 0 and player 1, comma-separated (default: random,random)",
    )
    p.add_argument("--seed", type=int, default=0, help="game seed (default: 0)")
    add_agent_seed_option(p)
    p.add_argument("--render", action="store_true", help="draw the kitchen at every step")
    p.add_argument(
        "--fps", type=float, default=20.0, help="frames per second with --render (default: 20)"
    )
    add_sandbox_options(p)
    output.add_json_option(p, "the score")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ahtbench.kitchens import registry as kitchens

    # a grid file is registered and checked as evaluate does, so its partners' ids resolve
    layout = kitchens.resolve(args.layout)
    names = [n.strip() for n in args.agents.split(",")]
    if len(names) != 2:
        raise UserError(f"--agents takes two players separated by a comma, got {args.agents!r}")
    from ahtbench.sandbox import Limits

    limits = Limits(**sandbox_limits(args))
    with contextlib.ExitStack() as stack:
        seat0, seat1 = (make_player(n, layout.name, stack, limits, args.agent_seed) for n in names)
        return _play(args, layout, names, seat0, seat1)


def _play(args: argparse.Namespace, layout, names: list[str], seat0, seat1) -> int:
    console = output.report_console(args.json)
    if args.render and console.is_terminal:
        with Live(console=console, auto_refresh=False) as live:

            def draw(state, returns):
                live.update(render_rich(state, 0, float(returns[0])), refresh=True)
                time.sleep(1.0 / max(args.fps, 1e-3))

            episodes = play(layout, seat0, seat1, 1, args.seed, on_step=draw)
    elif args.render:
        episodes = play(
            layout,
            seat0,
            seat1,
            1,
            args.seed,
            on_step=lambda state, returns: console.print(render_rich(state, 0, float(returns[0]))),
        )
    else:
        episodes = play(layout, seat0, seat1, 1, args.seed)
    console.print(
        f"{layout.name}: {names[0]} + {names[1]} scored [bold]{episodes.returns[0]:g}[/] "
        f"({int(episodes.soups[0])} soups) in 400 steps, seed {args.seed}"
    )
    if args.json:
        output.write_json(
            args.json,
            {
                "layout": layout.name,
                "agents": names,
                "seed": args.seed,
                "return": float(episodes.returns[0]),
                "soups": int(episodes.soups[0]),
                "steps": 400,
            },
        )
    return 0
