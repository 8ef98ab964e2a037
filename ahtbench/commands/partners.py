"""`ahtbench partners`: list the registered partners, show one, and cross-play them."""

from __future__ import annotations

import argparse
import fnmatch
from pathlib import Path

import numpy as np
from rich import box
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ahtbench import partners, stats
from ahtbench.backends import add_backend_arguments, backend_from_args
from ahtbench.commands import output
from ahtbench.errors import UserError
from ahtbench.evaluate.partner_set import PartnerSet
from ahtbench.kitchens import partner_set as kitchen_partners
from ahtbench.kitchens import registry as kitchens
from ahtbench.overcooked.layouts import LAYOUTS, get_layout
from ahtbench.partners import Category, Split
from ahtbench.train.entries import BUDGETS

SHOW_EPISODES = 20
CHEF = "chef/{layout}-v1"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "partners",
        help="the partner registry: list, show, cross-play",
        description="The registered partners: scripted chefs with human biases, floors, and "
        "(once added) behaviour-cloned and self-play partners. Held-out partners are the "
        "evaluator's; trainers may only load train-visible ones.",
    )
    sub = p.add_subparsers(dest="partners_command", metavar="ACTION", required=True)

    ls = sub.add_parser(
        "list",
        help="list partners as a table (or JSON)",
        description="List registered partners, filtered by any of the options.",
    )
    ls.add_argument(
        "--layout",
        help="only partners on this layout; a grid file shows the held-out set built for that "
        "kitchen (docs/kitchens.md)",
    )
    ls.add_argument(
        "--partner-budget",
        choices=tuple(BUDGETS),
        default="full",
        help="with a grid file: the budget of the self-play partners to show (default: full)",
    )
    ls.add_argument("--split", choices=[s.value for s in Split], help="only this split")
    ls.add_argument("--category", choices=[c.value for c in Category], help="only this category")
    output.add_json_option(ls, "the specs")
    ls.set_defaults(run=run_list)

    show = sub.add_parser(
        "show",
        help="one partner's spec and a short rollout with the chef",
        description="Print one partner's spec, then play it with the "
        "scripted chef on its layout in both seats.",
    )
    show.add_argument("id", help="partner id, e.g. chef-slowed-0.5/cramped_room-v1")
    show.add_argument(
        "--episodes",
        type=int,
        default=SHOW_EPISODES,
        help=f"episodes per seat (default: {SHOW_EPISODES})",
    )
    show.add_argument("--seed", type=int, default=0, help="game seed (default: 0)")
    output.add_json_option(show, "the spec and the returns with the chef")
    show.set_defaults(run=run_show)

    cross = sub.add_parser(
        "crossplay",
        help="every partner with every partner on one layout, both seats",
        description="Play every ordered pair of partners on one layout (so both seats) and "
        "print each partner's mean return; the full matrix goes to --csv / --json.",
    )
    cross.add_argument("--layout", required=True, help="layout name")
    cross.add_argument(
        "--episodes", type=int, default=10, help="episodes per ordered pair (default: 10)"
    )
    cross.add_argument("--seed", type=int, default=0, help="game seed of every pair (default: 0)")
    cross.add_argument("--split", choices=[s.value for s in Split], help="only this split")
    cross.add_argument(
        "--partners",
        default="*",
        metavar="GLOB",
        help="only partners whose id matches, e.g. 'chef*' (default: all)",
    )
    cross.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="processes playing pairs at once, or the CPUs of a Ray instance started for "
        "--backend ray (default: 1)",
    )
    add_backend_arguments(cross)
    output.add_json_option(cross, "the matrix")
    cross.add_argument("--csv", type=Path, metavar="PATH", help="write the matrix as CSV")
    cross.set_defaults(run=run_crossplay)

    audit = sub.add_parser(
        "audit",
        help="per held-out partner: alone, with the chef, with the best reference; informative?",
        description="For every held-out partner in the results files: R_floor (its return with "
        "the always-stay agent, i.e. alone), its return with the scripted chef, R_ref (the "
        "best reference's), the best reference entry and the spread between the reference "
        "entries' returns, and whether it is informative (R_ref - R_floor of at least "
        f"{stats.MIN_GAP:g}, one soup). Uninformative partners are left out of normalized "
        "scores.",
    )
    audit.add_argument("--layout", help="only partners on this layout")
    audit.add_argument(
        "--db",
        nargs="+",
        metavar="PATH",
        help="results files, merged (default: as `ahtbench leaderboard`: the bundled "
        "leaderboard/results.sqlite plus results/ahtbench.sqlite where it exists)",
    )
    output.add_json_option(audit, "the audit")
    audit.set_defaults(run=run_audit)


def _layout_name(name: str | None) -> str | None:
    if name is None:
        return None
    layout = get_layout(name)
    if layout.name not in LAYOUTS:
        raise UserError(f"partners exist only for the classic layouts: {', '.join(LAYOUTS)}")
    return layout.name


def _params_text(spec: partners.PartnerSpec) -> str:
    return ", ".join(f"{k}={v}" for k, v in spec.params) or "-"


def _kitchen_specs(args: argparse.Namespace) -> tuple[list, str, list[str]] | None:
    """(specs, set version, notes) of a custom kitchen's set, or None for a classic layout."""
    if args.layout is None:
        return None
    layout = kitchens.resolve(args.layout)
    if not kitchens.is_custom(layout.name):
        return None
    notes = [kitchen_partners.NO_HUMAN_PROXY.format(kitchen=layout.name)]
    budget = args.partner_budget
    if not kitchen_partners.self_play_index(layout.name, budget).is_file():
        budget = None
        notes.append(
            f"its 2 held-out self-play partners ({args.partner_budget} budget) are not trained "
            "yet: the first `ahtbench evaluate --layouts FILE` trains them"
        )
    chosen = PartnerSet(kitchen_partners.registry_name(layout.name, budget))
    specs = [
        s
        for s in chosen.specs.values()
        if (args.split is None or s.split == args.split)
        and (args.category is None or s.category == args.category)
    ]
    return specs, chosen.version, notes


def run_list(args: argparse.Namespace) -> int:
    kitchen = _kitchen_specs(args)
    if kitchen is None:
        specs = partners.select(_layout_name(args.layout), args.split, args.category)
        version, notes = f"v{partners.PARTNER_SET_VERSION}", []
    else:
        specs, version, notes = kitchen
    if args.json:
        output.write_json(args.json, [s.to_dict() for s in specs])
    console = output.report_console(args.json)
    # Long ids fold rather than being cut, so they stay whole; descriptions only where they fit.
    described = console.width >= 140
    table = Table(
        title=f"{len(specs)} partners (partner set {version})",
        box=box.SIMPLE_HEAD,
    )
    table.add_column("id", overflow="fold", ratio=3)
    for col in ("category", "split"):
        table.add_column(col, no_wrap=True)
    table.add_column("params", overflow="fold", ratio=2)
    if described:
        table.add_column("description")
    for s in specs:
        split = f"[bold]{s.split}[/]" if s.held_out else str(s.split)
        row = [s.id, str(s.category), split, _params_text(s)]
        table.add_row(*row, *([s.description] if described else []))
    console.print(table)
    for note in notes:
        console.print(note, highlight=False, soft_wrap=True)
    return 0


def _half_ci(returns: np.ndarray) -> float:
    """Half the width of the normal 95% CI of the mean (0 for one episode)."""
    return float(1.96 * returns.std(ddof=1) / np.sqrt(len(returns))) if len(returns) > 1 else 0.0


def _mean_ci(returns: np.ndarray) -> str:
    return f"{returns.mean():.1f} ± {_half_ci(returns):.1f}"


def run_show(args: argparse.Namespace) -> int:
    from ahtbench.rollout import play

    if args.episodes < 1:
        raise UserError("--episodes must be at least 1")
    spec = partners.get_spec(args.id)
    console = output.report_console(args.json)
    table = Table(show_header=False, title=spec.id)
    for key, value in spec.to_dict().items():
        if key == "params":
            value = _params_text(spec)
        table.add_row(key, "-" if value is None else str(value))
    console.print(table)
    chef = partners.get_spec(CHEF.format(layout=spec.layout))
    with console.status(f"playing {args.episodes} episodes per seat with {chef.id}"):
        first = play(spec.layout, spec.make(), chef.make(), args.episodes, args.seed).returns
        second = play(spec.layout, chef.make(), spec.make(), args.episodes, args.seed).returns
    console.print(
        f"with {chef.id}, {args.episodes} episodes per seat (mean return ± 95% CI): "
        f"partner in seat 0 [bold]{_mean_ci(first)}[/], in seat 1 [bold]{_mean_ci(second)}[/]",
        highlight=False,
        soft_wrap=True,
    )
    if args.json:
        seats = {
            f"partner_in_seat_{seat}": {"mean": float(r.mean()), "ci95_half_width": _half_ci(r)}
            for seat, r in ((0, first), (1, second))
        }
        payload = {"spec": spec.to_dict(), "with": chef.id, "episodes": args.episodes}
        output.write_json(args.json, {**payload, "seed": args.seed, **seats})
    return 0


def run_crossplay(args: argparse.Namespace) -> int:
    layout = _layout_name(args.layout)
    if args.episodes < 1:
        raise UserError("--episodes must be at least 1")
    if args.workers < 1:
        raise UserError("--workers must be at least 1")
    ids = [
        s.id
        for s in partners.select(layout, args.split)
        if fnmatch.fnmatchcase(s.id, args.partners)
    ]
    if not ids:
        raise UserError(
            f"no partner on {layout} matches {args.partners!r}; see `ahtbench partners list`"
        )
    console = output.report_console(args.json)
    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    )
    with progress:
        task = progress.add_task(f"cross-play on {layout}", total=len(ids) ** 2)
        frame = partners.crossplay(
            layout,
            ids,
            args.episodes,
            args.seed,
            on_pair=lambda a, b: progress.update(task, advance=1, description=f"{a} + {b}"),
            backend=backend_from_args(args),
            workers=args.workers,
        )
    if args.csv:
        frame.to_csv(args.csv, index=False)
    if args.json:
        payload = {
            "layout": layout,
            "partner_set_version": partners.PARTNER_SET_VERSION,
            "episodes": args.episodes,
            "seed": args.seed,
            "pairs": frame.to_dict(orient="records"),
        }
        output.write_json(args.json, payload)

    table = Table(
        title=f"cross-play on {layout}: mean return over {len(ids)} partners, "
        f"{args.episodes} episodes per ordered pair"
    )
    # The layout is in the title, so rows name partners by family and version only.
    for col in (f"partner (…/{layout})", "as seat 0", "as seat 1", "with itself", "with the chef"):
        table.add_column(col, justify="right" if col.startswith(("as", "with")) else "left")
    chef = CHEF.format(layout=layout)
    for pid in ids:
        as0, as1 = frame[frame.seat0 == pid], frame[frame.seat1 == pid]
        itself = frame[(frame.seat0 == pid) & (frame.seat1 == pid)]["mean"].iloc[0]
        with_chef = frame[
            ((frame.seat0 == pid) & (frame.seat1 == chef))
            | ((frame.seat1 == pid) & (frame.seat0 == chef))
        ]["mean"]
        table.add_row(
            pid.replace(f"/{layout}", ""),
            f"{as0['mean'].mean():.1f}",
            f"{as1['mean'].mean():.1f}",
            f"{itself:.1f}",
            f"{with_chef.mean():.1f}" if len(with_chef) else "-",
        )
    console.print(table)
    for path in (args.csv, args.json):
        if path and not output.json_to_stdout(path):
            console.print(f"wrote {path}")
    return 0


def _num(value: float | None, digits: int = 1) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def run_audit(args: argparse.Namespace) -> int:
    from ahtbench import leaderboard as lb

    layout = _layout_name(args.layout)
    paths = [Path(p) for p in args.db] if args.db else lb.default_db_paths()
    results = lb.load_results(paths)
    audits = lb.audit_partners(results, [layout] if layout else None)
    if args.json:
        payload = {
            "partner_set_version": results.partner_set_version,
            "min_gap": stats.MIN_GAP,
            "results": list(results.sources),
            "partners": [a.to_dict() for a in audits],
        }
        output.write_json(args.json, payload)
    console = output.report_console(args.json)
    table = Table(
        title=f"held-out partners in {', '.join(results.sources)} (partner set "
        f"{results.partner_set_version}): mean return, both seats",
        box=box.SIMPLE_HEAD,
        caption="alone: R_floor, with the always-stay agent; R_ref: the best reference but the "
        "floor; gap: R_ref - R_floor; spread: highest minus lowest reference entry; "
        f"informative: gap >= {stats.MIN_GAP:g}",
        caption_justify="left",
    )
    table.add_column("partner", overflow="fold")
    table.add_column("category")
    for col in ("alone", "chef", "R_ref", "gap", "best entry", "its return", "spread"):
        table.add_column(col, justify="left" if col == "best entry" else "right")
    table.add_column("informative")
    for a in audits:
        best = a.best_entry
        table.add_row(
            a.partner_id,
            a.category,
            _num(a.floor_return),
            _num(a.chef_return),
            _num(a.reference_return),
            _num(a.gap),
            best or "-",
            _num(a.entry_returns[best]) if best else "-",
            _num(a.entry_spread),
            "yes" if a.informative else "[bold]no[/]",
        )
    console.print(table)
    for lay in dict.fromkeys(a.layout for a in audits):
        mine = [a for a in audits if a.layout == lay]
        left_out = [a.partner_id.split("/")[0] for a in mine if not a.informative]
        console.print(
            f"{lay}: {len(mine) - len(left_out)} of {len(mine)} partners informative"
            + (f"; left out: {', '.join(left_out)}" if left_out else ""),
            highlight=False,
            soft_wrap=True,
        )
    if args.json and not output.json_to_stdout(args.json):
        console.print(f"wrote {args.json}")
    return 0
