"""`ahtbench leaderboard`: rank every evaluated agent, print the paper-style table, compare two
agents, or refresh the bundled leaderboard in leaderboard/."""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

from rich.console import Console

from ahtbench import leaderboard as lb
from ahtbench import stats
from ahtbench.backends import add_backend_arguments, backend_from_args
from ahtbench.commands import output
from ahtbench.commands.options import add_list_option
from ahtbench.errors import UserError
from ahtbench.leaderboard import formats as fmt


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "leaderboard",
        help="rank every evaluated agent by normalized score; paper-style table; compare two",
        description="Rank the agents in results files by their overall normalized score (95% "
        "CIs), with columns per partner category and layout, as a terminal table, Markdown, "
        "CSV, LaTeX or a static HTML page with plots. The reference entries "
        "(agents/reference) are marked, and so are two floor rows (the always-stay agent and "
        "the random example agent), which show where doing nothing lands; any other "
        "submission is ranked among them. The tables "
        "are a function of the results files alone (and, for training cost and learning "
        "curves, of the entries' manifests).",
        epilog="Newcomer flow: `ahtbench evaluate agents/examples/random_agent.py`, then "
        "`ahtbench leaderboard`: the default --db merges your results/ahtbench.sqlite into the "
        "bundled leaderboard/results.sqlite, so your agent is ranked among the reference "
        "entries without changing the bundled file.",
    )
    p.add_argument(
        "--db",
        nargs="+",
        metavar="PATH",
        help="results files to show, merged (default: the bundled leaderboard/results.sqlite "
        f"plus {lb.USER_DB} where it exists; with --refresh: leaderboard/results.sqlite)",
    )
    add_list_option(
        p,
        "--layouts",
        metavar="LAYOUT",
        help="only these layouts (default: all five); a grid file or custom kitchen name shows "
        "that kitchen's own board (docs/kitchens.md)",
    )
    add_list_option(
        p,
        "--categories",
        metavar="CATEGORY",
        help="only partners of these categories, e.g. human-proxy slowed (default: all)",
    )
    p.add_argument(
        "--ci",
        choices=stats.CI_METHODS,
        default=stats.CI_PARTNERS,
        help="what the 95%% CIs of the scores resample: partners (within each layout and "
        "category, then their episodes; the default) or episodes only (the partners stay)",
    )
    p.add_argument(
        "--format",
        nargs="+",
        choices=fmt.FORMATS,
        metavar="FORMAT",
        help=f"one or more of {', '.join(fmt.FORMATS)} (default: terminal; with --refresh: md "
        "csv html). Without --out, each is printed; with --out, files are written",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="write the files of each format here (md: leaderboard.md + plots/*.svg; csv: "
        "leaderboard.csv, crossplay.csv, paper.csv; latex: leaderboard.tex; html: index.html); "
        "with --paper or --compare: paper.* or compare.* (default with --refresh: leaderboard/)",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--paper",
        action="store_true",
        help="the paper-style table instead: proxy-human return ± SE per layout for SP, BR(8), "
        "BR(16), BR(32), BR(H_speed), BR(H_gamma) and training cost; with cramped_room, the seed "
        "paper's Table 1 beside it (e.g. --paper --format md --layouts cramped_room)",
    )
    mode.add_argument(
        "--compare",
        nargs="+",
        metavar="NAME",
        help="A B: per-category differences A - B with paired bootstrap CIs (pairs: the same "
        "partner, layout and seat); A B C ...: whether the ordering A < B < C ... holds, one "
        "row per step (later minus earlier)",
    )
    mode.add_argument(
        "--human",
        nargs="?",
        const="*",
        metavar="STUDY",
        help="games with people from `ahtbench serve` instead: each agent's return with people "
        "and every pair's difference A - B paired within participants, with bootstrap CIs "
        "over participants (STUDY: one study; default: all studies pooled)",
    )
    mode.add_argument(
        "--refresh",
        action="store_true",
        help="re-evaluate the reference entries (agents/reference/<key>.py, skipping "
        "missing ones) and the random example agent (a floor row) into "
        "leaderboard/results.sqlite, adding the chef and floor reference runs it lacks, then "
        "regenerate leaderboard/",
    )
    p.add_argument(
        "--entries",
        metavar="DIR",
        type=Path,
        default=lb.ENTRIES_DIR,
        help="folder of the reference entries: <key>.py agent files, <layout>/<key>.json "
        "manifests and .csv learning curves (default: agents/reference)",
    )
    refresh = p.add_argument_group("with --refresh")
    refresh.add_argument(
        "--episodes",
        type=int,
        metavar="N",
        help="episodes per partner, layout and seat (default: the evaluator's, 100)",
    )
    refresh.add_argument(
        "--workers", type=int, default=1, metavar="N", help="evaluation processes (default: 1)"
    )
    refresh.add_argument(
        "--registry", metavar="MODULE", help="partner registry module (default: ahtbench.partners)"
    )
    add_backend_arguments(refresh)
    output.add_json_option(p, "the table shown (its rows as in the csv format, its notes)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    out = output.report_console(args.json)
    err = output.console(stderr=True)
    formats = args.format or (["md", "csv", "html"] if args.refresh else ["terminal"])
    out_dir = Path(args.out) if args.out else (lb.BUNDLED_DIR if args.refresh else None)
    if args.refresh:
        db = Path(args.db[0]) if args.db else lb.BUNDLED_DB
        if args.db and len(args.db) > 1:
            raise UserError("--refresh writes one results file; pass a single --db")
        plan = lb.refresh_plan(args.entries)
        for label, path in plan.missing:
            err.print(f"skipping {label}: {path} does not exist", highlight=False)
        _refresh(plan, db, args, err)
        paths = [db]
    else:
        paths = [Path(p) for p in args.db] if args.db else lb.default_db_paths()
    if args.human:
        from ahtbench.web import report

        study = report.study_report(paths, None if args.human == "*" else args.human)
        view, csv_text = report.study_view(study), report.study_csv(study)
        return _emit_single(view, csv_text, formats, out_dir, out, err, args.json)
    results = lb.load_results(paths, layout=_custom_kitchen(args.layouts))

    if args.compare and len(args.compare) != 2:  # an ordering (compare_chain refuses one name)
        chain = lb.compare_chain(results, args.compare, args.layouts, args.categories)
        paper = lb.paper_table(results, chain[0].layouts, args.entries)
        view = fmt.chain_view(chain, paper)
        return _emit_single(view, fmt.chain_csv(chain), formats, out_dir, out, err, args.json)
    if args.compare:
        cmp = lb.compare(results, *args.compare, args.layouts, args.categories)
        view = fmt.comparison_view(cmp)
        csv_text = fmt.comparison_csv(cmp)
        return _emit_single(view, csv_text, formats, out_dir, out, err, args.json)
    if args.paper:
        paper = lb.paper_table(results, args.layouts, args.entries)
        view = fmt.paper_view(paper)
        return _emit_single(view, fmt.paper_csv(paper), formats, out_dir, out, err, args.json)

    board = lb.leaderboard(results, args.layouts, args.categories, ci=args.ci)
    needs_paper = any(f != "terminal" for f in formats)
    paper = lb.paper_table(results, args.layouts, args.entries) if needs_paper else None
    curves = lb.learning_curves(board.layouts, args.entries) if needs_paper else {}
    if "terminal" in formats:
        out.print(fmt.rich_table(fmt.ranking_view(board)))
    if args.json:
        _write_json(args.json, fmt.ranking_view(board), fmt.ranking_csv(board))
    if out_dir is not None:
        files = fmt.leaderboard_files(board, paper, curves, formats)
        _report(fmt.write_outputs(files, out_dir), out_dir, err)
        return 0
    text = {
        "md": lambda: fmt.leaderboard_markdown(board, paper),
        "csv": lambda: fmt.ranking_csv(board),
        "latex": lambda: fmt.leaderboard_latex(board, paper),
        "html": lambda: fmt.leaderboard_html(board, paper, curves),
    }
    for f in formats:
        if f in text:
            output.report_file(args.json).write(text[f]())
    return 0


def _custom_kitchen(layouts: list[str] | None) -> str | None:
    """The custom kitchen that --layouts names (its own board: its partner set is its own), or
    None for classic layouts.

    Raises:
        UserError: a custom kitchen beside other layouts.
    """
    from ahtbench.leaderboard.results import kitchen_key
    from ahtbench.overcooked.layouts import KITCHEN_NAME

    keys = [kitchen_key(name) for name in layouts or ()]
    custom = [k for k in keys if KITCHEN_NAME.match(k)]  # other names: resolve_layouts
    if custom and len(set(keys)) > 1:
        raise UserError(
            f"show a custom kitchen on its own (--layouts {custom[0]}): its partner set is its "
            "own, and it never enters the classic ranking"
        )
    return custom[0] if custom else None


def _refresh(plan: lb.RefreshPlan, db: Path, args: argparse.Namespace, err: Console) -> None:
    """Evaluate the found entries one by one, with a progress bar on a terminal."""
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
    from rich.progress import Progress as RichProgress

    from ahtbench.evaluate import Progress

    if not plan.found:
        lb.refresh(plan, db)  # raises the UserError that says what is missing
    for run in plan.runs(args.layouts):
        where = f" ({run.partners} on {', '.join(run.layouts)})" if run.partners != "*" else ""
        seed = "" if run.agent_seed is None else f" --agent-seed {run.agent_seed}"
        err.print(f"evaluating {run.label} ({run.path}{seed}){where} into {db}", highlight=False)
        columns = (
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("runs"),
            TimeElapsedColumn(),
        )
        with RichProgress(
            *columns, console=err, transient=True, disable=not err.is_terminal
        ) as bar:
            task = bar.add_task(run.label, total=None)
            progress = Progress(
                start=lambda total, t=task: bar.update(t, total=total),
                advance=lambda runs, episodes, t=task: bar.update(t, advance=runs),
                note=lambda text, t=task, name=run.label: bar.update(
                    t, description=f"{name}: {text}"
                ),
            )
            evaluation = lb.evaluate_run(
                run,
                db,
                args.episodes,
                args.workers,
                args.registry,
                progress=progress,
                backend=backend_from_args(args),
            )
        played = 2 * (len(evaluation.pairs) - evaluation.skipped)
        err.print(f"{run.label}: {played} runs played, {2 * evaluation.skipped} already stored")
    _refresh_train_fit(plan, db, args, err)
    lb.compact(db)


def _refresh_train_fit(plan: lb.RefreshPlan, db: Path, args: argparse.Namespace, err) -> None:
    """Each entry's return with its own training partners, where their weights are here."""
    from ahtbench.evaluate import train_fit
    from ahtbench.overcooked.layouts import ALIASES, LAYOUTS

    layouts = [ALIASES.get(x, x) for x in args.layouts] if args.layouts else list(LAYOUTS)
    fits = train_fit.plan_train_fit(args.entries, layouts)
    skipped: dict[str, dict[str, int]] = {}  # entry label -> reason -> checkpoints
    for fit in (f for f in fits if f.unavailable):
        reasons = skipped.setdefault(fit.entry.label, {})
        reasons[fit.unavailable] = reasons.get(fit.unavailable, 0) + 1
    for label, reasons in skipped.items():
        why = "; ".join(f"{n} because {reason}" for reason, n in reasons.items())
        err.print(f"train fit of {label} skipped for {sum(reasons.values())} checkpoints: {why}")
    kwargs = {"episodes": args.episodes} if args.episodes else {}
    written = train_fit.evaluate_train_fit(
        fits, db, args.entries, progress=lambda text: err.print(text, highlight=False), **kwargs
    )
    err.print(f"train fit: {written} runs played", highlight=False)


def _emit_single(view, csv_text: str, formats, out_dir: Path | None, out, err, json_path) -> int:
    if "terminal" in formats:
        out.print(fmt.rich_table(view))
    if json_path:
        _write_json(json_path, view, csv_text)
    if out_dir is not None:
        files = fmt.single_view_files(view, csv_text, formats)
        _report(fmt.write_outputs(files, out_dir), out_dir, err)
        return 0
    for f in formats:
        for body in fmt.single_view_files(view, csv_text, [f]).values():
            output.report_file(json_path).write(body)
    return 0


# Columns that name things: kept as text even where a name looks like a number.
_NAME_COLUMNS = frozenset("name fingerprint partner_id entry label a b earlier later".split())


def _write_json(path: str, view, csv_text: str) -> None:
    """The shown table for machines: its csv rows (numbers as numbers, '' as null) and notes."""
    rows = [
        {k: v if k in _NAME_COLUMNS else _csv_value(v) for k, v in record.items()}
        for record in csv.DictReader(io.StringIO(csv_text))
    ]
    output.write_json(path, {"title": view.title, "rows": rows, "notes": list(view.notes)})


def _csv_value(text: str) -> int | float | str | None:
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _report(paths: list[Path], out_dir: Path, err: Console) -> None:
    names = ", ".join(str(p.relative_to(out_dir)) for p in paths if p.parent == out_dir)
    err.print(f"wrote {len(paths)} files to {out_dir}: {names}", highlight=False)
