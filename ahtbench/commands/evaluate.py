"""`ahtbench evaluate PATH`: score a submission against every held-out partner and store it."""

from __future__ import annotations

import argparse
import dataclasses
import time
import typing

from rich import box
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.progress import Progress as RichProgress
from rich.table import Table
from rich.text import Text

from ahtbench.commands import output
from ahtbench.commands.options import add_allow_path_option, add_list_option
from ahtbench.evaluate import EvalConfig, Evaluation, Progress, evaluate


def _option_type(annotation) -> type:
    """int, float or str from a field's type hint (``X | None`` counts as X)."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    return args[0] if args else annotation


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="score an agent against every held-out partner (cross-play) and store the results",
        description="Play a submission (an agent .py file, a checkpoint .pt or an ONNX model "
        ".onnx) with every held-out partner of the chosen layouts, in both seats, with fixed "
        "seeds; store every episode in the results file and print a summary. Rerunning the "
        "same command resumes.",
    )
    hints = typing.get_type_hints(EvalConfig)
    for f in dataclasses.fields(EvalConfig):
        help_text = f.metadata["help"]
        if f.name == "path":
            p.add_argument("path", metavar="PATH", help=help_text)
        elif f.name == "layouts":
            add_list_option(p, "--layouts", metavar="LAYOUT", help=help_text)
        elif f.name == "allow_path":
            add_allow_path_option(p)
        elif f.name == "json":
            output.add_json_option(p, "the summary")
        elif hints[f.name] is bool:
            p.add_argument(
                f"--{f.name.replace('_', '-')}", dest=f.name, action="store_true", help=help_text
            )
        else:
            default = f.default
            choices = f.metadata.get("choices")
            p.add_argument(
                f"--{f.name.replace('_', '-')}",
                dest=f.name,
                type=_option_type(hints[f.name]),
                default=default,
                choices=choices,
                metavar=None if choices else f.metadata.get("metavar", f.name.upper()),
                help=f"{help_text}"
                + ("" if "default" in help_text or default is None else f" (default: {default})"),
            )
    # the name --memory-limit had before 0.2.0's other limits were named alike; kept working
    p.add_argument(
        "--memory-mb",
        dest="memory_limit",
        type=int,
        default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )
    p.set_defaults(run=run)


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(EvalConfig)}
    if values["layouts"] is not None:
        values["layouts"] = tuple(values["layouts"])
    values["allow_path"] = tuple(values["allow_path"])
    return EvalConfig(**values)


class _EpisodesPerSecond(ProgressColumn):
    def render(self, task) -> Text:
        elapsed = task.elapsed or 0.0
        rate = task.fields.get("episodes", 0) / elapsed if elapsed > 0 else 0.0
        return Text(f"{rate:,.0f} episodes/s", style="progress.data.speed")


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    json_to_stdout = output.json_to_stdout(config.json)
    if json_to_stdout:  # written here, after the tables, rather than as a file named '-'
        config = dataclasses.replace(config, json=None)
    err = output.console(stderr=True)
    out = output.report_console(args.json)
    columns = (
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        _EpisodesPerSecond(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
    )
    started = time.perf_counter()
    with RichProgress(*columns, console=err, transient=True, disable=not err.is_terminal) as bar:
        task = bar.add_task("evaluating", total=None, episodes=0)

        def advance(runs: int, episodes: int) -> None:
            done = bar.tasks[0].fields["episodes"] + episodes
            bar.update(task, advance=runs, episodes=done)

        progress = Progress(
            start=lambda total: bar.update(task, total=total, description="evaluating"),
            advance=advance,
            note=lambda text: bar.update(task, description=text),
            say=lambda text: err.print(text, highlight=False, soft_wrap=True),
        )
        evaluation = evaluate(config, progress=progress)
    wall = time.perf_counter() - started
    for table in summary_tables(evaluation):
        out.print(table)
    for note in evaluation.summary.get("notes", []):
        out.print(note, highlight=False, soft_wrap=True)
    played = 2 * (len(evaluation.pairs) - evaluation.skipped)
    skipped = f" ({2 * evaluation.skipped} already stored)" if evaluation.skipped else ""
    unenforced = evaluation.unenforced and evaluation.config.isolation != "none"
    missing = f" (not enforced here: {'; '.join(evaluation.unenforced)})" if unenforced else ""
    out.print(
        f"{evaluation.record.name}: {played} runs played in {wall:.1f} s{skipped}, isolation "
        f"{evaluation.config.isolation}{missing}; "
        f"results in {config.db}" + (f", summary in {config.json}" if config.json else ""),
        highlight=False,
    )
    if json_to_stdout:
        output.write_json(output.STDOUT, evaluation.summary)
    return 0


def _fmt(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _ci(ci: list, digits: int) -> str:
    return f"{_fmt(ci[0], digits)}–{_fmt(ci[1], digits)}"


CI_TITLE = {
    "partners": "resampling partners within each layout and category, then episodes",
    "episodes": "resampling episodes only",
}


def _uninformative_text(left_out: list[dict]) -> str:
    """The sentence that counts and names the partners left out of normalized scores."""
    if not left_out:
        return "Every partner is informative."
    names = ", ".join(t["partner_id"] for t in left_out)
    return f"Left out of normalized scores ({len(left_out)} partners): {names}."


def summary_tables(evaluation: Evaluation) -> tuple[Table, Table]:
    """(mean return by partner category x layout, scores by category with 95% CIs)."""
    s = evaluation.summary
    layouts = s["layouts"]
    title = f"{s['submission']['name']}: {s['episodes_per_seat']} episodes per partner and seat"
    by_layout = Table(title=f"{title}: mean return", title_justify="left", box=box.SIMPLE_HEAD)
    by_layout.add_column("category")
    for layout in layouts:
        by_layout.add_column(layout.replace("_", " "), justify="right")
    by_layout.add_column("all", justify="right")
    rows = [*s["categories"].items(), ("all", s["overall"])]
    for name, group in rows:
        cells = [
            s["by_layout"][lay] if name == "all" else s["by_category_layout"].get(f"{name}|{lay}")
            for lay in layouts
        ]
        by_layout.add_row(
            name,
            *(_fmt(c["mean_return"]) if c else "" for c in cells),
            _fmt(group["mean_return"]),
            style="bold" if name == "all" else None,
        )
    scores = Table(
        title=f"scores over partners, with 95% bootstrap CIs ({CI_TITLE.get(s['ci'], s['ci'])})",
        title_justify="left",
        box=box.SIMPLE_HEAD,
        caption=f"n: informative / all partners; norm.: {s['normalizer']}; averaged over the "
        "informative "
        "partners; IQM: interquartile mean of the same scores. "
        + _uninformative_text(s["uninformative"]),
        caption_justify="left",
    )
    for column in ("category", "n", "return", "CI", "norm.", "CI", "IQM", "CI"):
        scores.add_column(column, justify="left" if column == "category" else "right")
    for name, g in rows:
        scores.add_row(
            name,
            f"{g['n_normalized']}/{g['n_tasks']}",
            _fmt(g["mean_return"]),
            _ci(g["mean_return_ci"], 1),
            _fmt(g["normalized"], 2),
            _ci(g["normalized_ci"], 2),
            _fmt(g["iqm"], 2),
            _ci(g["iqm_ci"], 2),
            style="bold" if name == "all" else None,
        )
    return by_layout, scores
