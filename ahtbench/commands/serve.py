"""`ahtbench serve`: a browser game in which people cook with agents, recorded as human data."""

from __future__ import annotations

import argparse
import ipaddress
import re
import socket

from ahtbench.commands.options import (
    add_agent_seed_option,
    add_list_option,
    add_sandbox_options,
    sandbox_limits,
)
from ahtbench.errors import UserError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
_STUDY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def register(subparsers) -> None:
    from ahtbench.evaluate.config import DEFAULT_DB
    from ahtbench.overcooked.engine import HORIZON
    from ahtbench.sandbox import Limits
    from ahtbench.web.game import DEFAULT_FPS

    p = subparsers.add_parser(
        "serve",
        help="a browser game: people play one seat with an agent in the other, recorded",
        description="Serve a browser game in which a person plays one seat (arrow keys + space) "
        "and an agent the other, on the real engine at a fixed tick. Each game is stored in the "
        "results file with partner id human:<study>; `ahtbench data export-human` writes the "
        "games out as human data. Binds to 127.0.0.1 unless --host says otherwise (which then "
        "needs --token).",
    )
    p.add_argument(
        "--agents",
        nargs="+",
        default=["reference:chef"],
        metavar="AGENT",
        help="agents to team people with: an agent .py file, checkpoint .pt or ONNX model "
        ".onnx (run in the "
        "evaluator's sandbox), a reference entry (sp, br8, ...), or reference:chef, random, "
        "idle; NAME=AGENT stores it under NAME (default: reference:chef)",
    )
    add_agent_seed_option(p)
    p.add_argument(
        "--watch",
        metavar="A,B",
        help="instead of a study, show two agents (any of what --agents takes) playing each "
        "other in the page, for debugging by eye; nothing is stored",
    )
    add_list_option(
        p,
        "--layouts",
        default=["cramped_room"],
        metavar="LAYOUT",
        help="layouts of the study (default: cramped_room)",
    )
    p.add_argument(
        "--host", default=DEFAULT_HOST, help=f"address to bind (default: {DEFAULT_HOST})"
    )
    p.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help=f"port (default: {DEFAULT_PORT}; 0: any)"
    )
    p.add_argument(
        "--fps",
        type=float,
        default=DEFAULT_FPS,
        metavar="F",
        help=f"engine steps per second (default: {DEFAULT_FPS:.2f}, a 150 ms tick: the rate of "
        "Carroll et al.'s human games)",
    )
    p.add_argument(
        "--study",
        default="default",
        metavar="NAME",
        help="study name: games are stored with partner human:NAME, and each participant plays "
        "the study's agents and layouts in a counterbalanced order (default: default)",
    )
    p.add_argument("--db", default=DEFAULT_DB, metavar="PATH", help="SQLite results file")
    p.add_argument(
        "--token",
        metavar="TOKEN",
        help="access token every page and socket must carry (?token=TOKEN); required when "
        "--host is not a loopback address",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=HORIZON,
        metavar="N",
        help=f"steps per game (default: {HORIZON}); shorter games are for tests and practice "
        "and are stored with category human-short, which no score counts",
    )
    p.add_argument(
        "--games",
        type=int,
        metavar="N",
        help="games per participant (default: one per agent and layout)",
    )
    p.add_argument(
        "--call-timeout",
        type=float,
        default=Limits.call_s,
        metavar="S",
        help=f"seconds one agent call may take before the agent counts as failed (default: "
        f"{Limits.call_s:g}, as evaluate)",
    )
    p.add_argument(
        "--load-timeout",
        type=float,
        default=Limits.load_s,
        metavar="S",
        help=f"seconds an agent may take to load (default: {Limits.load_s:g}, as evaluate)",
    )
    add_sandbox_options(p)
    p.set_defaults(run=run)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def build_config(args: argparse.Namespace):
    """Check the options and resolve the agents (loading each once) into a `ServeConfig`."""
    from ahtbench.evaluate.partner_set import PartnerSet
    from ahtbench.kitchens import require_playable
    from ahtbench.overcooked.engine import HORIZON
    from ahtbench.overcooked.layouts import LAYOUTS, get_layout
    from ahtbench.sandbox import Limits
    from ahtbench.web.app import ServeConfig
    from ahtbench.web.players import resolve_agent

    if not _STUDY_NAME.fullmatch(args.study):
        raise UserError(
            f"--study {args.study!r}: use letters, digits, '_', '.' and '-' (at most 64)"
        )
    if not 0.5 <= args.fps <= 100:
        raise UserError(f"--fps must lie between 0.5 and 100, got {args.fps:g}")
    if not 1 <= args.steps <= HORIZON:
        raise UserError(f"--steps must lie between 1 and {HORIZON}, got {args.steps}")
    if args.games is not None and args.games < 1:
        raise UserError(f"--games must be at least 1, got {args.games}")
    if not is_loopback(args.host) and not args.token:
        raise UserError(
            f"--host {args.host} lets other machines connect: give an access token with "
            "--token (see docs/threat-model.md), or keep the default 127.0.0.1"
        )
    if args.token is not None and len(args.token) < 16:
        raise UserError("--token must be at least 16 characters (e.g. `openssl rand -hex 16`)")
    layouts = []
    for name in args.layouts:
        layout = get_layout(name)
        require_playable(layout)  # an unplayable grid is named as such, not just as custom
        if layout.name not in LAYOUTS:
            raise UserError(f"--layouts: use the classic layouts ({', '.join(LAYOUTS)})")
        if layout.name not in layouts:
            layouts.append(layout.name)
    limits = Limits(load_s=args.load_timeout, call_s=args.call_timeout, **sandbox_limits(args))
    version = PartnerSet().version
    watch = None
    if args.watch:
        names = [n.strip() for n in args.watch.split(",")]
        if len(names) != 2 or not all(names):
            raise UserError(f"--watch takes two agents separated by a comma, got {args.watch!r}")
        watch = tuple(resolve_agent(n, version, limits, args.agent_seed) for n in names)
    agents = tuple(resolve_agent(a, version, limits, args.agent_seed) for a in args.agents)
    names = [a.name for a in agents]
    if len(set(names)) != len(names):
        raise UserError(f"--agents names an agent twice ({', '.join(names)}); use NAME=AGENT")
    config = ServeConfig(
        agents=agents,
        layouts=tuple(layouts),
        db=args.db,
        study=args.study,
        tick_s=1.0 / args.fps,
        steps=args.steps,
        games_per_participant=args.games,
        token=args.token,
        limits=limits,
        watch=watch,
    )
    if not config.pairs:
        raise UserError("none of --agents plays any of --layouts (a checkpoint plays only its own)")
    return config


def run(args: argparse.Namespace) -> int:
    try:
        import uvicorn

        from ahtbench.web.app import TRANSPORT_MAX_BYTES, create_app
    except ImportError as err:
        raise UserError(
            f"ahtbench serve needs the web extra ({err.name} is missing): pip install -e '.[web]'"
        ) from None
    config = build_config(args)
    family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
    except OSError as err:
        sock.close()
        raise UserError(f"cannot listen on {args.host}:{args.port}: {err.strerror}") from None
    sock.listen(128)  # connections made before the app has started wait in the backlog
    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if family == socket.AF_INET6 else host
    query = f"?token={config.token}" if config.token else ""
    agents = ", ".join(a.name for a in config.agents)
    print(
        f"serving study {config.study} on http://{shown}:{port}/{query} (agents: {agents}; "
        f"layouts: {', '.join(config.layouts)}; {config.steps} steps at "
        f"{1000 * config.tick_s:.0f} ms; results in {config.db}); Ctrl-C stops",
        flush=True,
    )
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(config),
            log_level="warning",
            ws="websockets-sansio",
            ws_max_size=TRANSPORT_MAX_BYTES,
            ws_per_message_deflate=False,
            lifespan="on",
        )
    )
    server.run(sockets=[sock])
    return 0
