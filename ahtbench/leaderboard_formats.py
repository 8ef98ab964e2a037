"""Rendering the leaderboard's data as terminal tables, Markdown, CSV, LaTeX, SVG plots and a
static HTML page; every function is pure (data in, text out) except `write_outputs`.

Display tables (`View`) are built once from the data in `ahtbench.leaderboard` and then rendered
by each format, so the terminal, Markdown, LaTeX and HTML tables always agree. CSV files are
tidy exports of the same data with full-precision numbers, one value per column.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape
from pathlib import Path

import numpy as np

from ahtbench import plots, stats
from ahtbench.evaluate.references import FLOOR
from ahtbench.leaderboard import (
    FLOOR_ROLE,
    PAPER_LAYOUT,
    PROXY_HUMAN,
    REFERENCE,
    Comparison,
    Curve,
    Leaderboard,
    PaperTable,
    Provenance,
    TrainingCost,
)

FORMATS = ("terminal", "md", "csv", "latex", "html")
CI_TEXT = "95% bootstrap CI"
CI_METHOD_TEXT = {
    stats.CI_PARTNERS: "resampling partners within each layout and category, then their episodes",
    stats.CI_EPISODES: "resampling episodes within each partner and seat, the partners fixed",
}
ROLE_TEXT = {REFERENCE: "reference", FLOOR_ROLE: "floor"}
FLOOR_NAME = FLOOR.name


# -- display tables ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """A table cell: its text and the value the HTML page sorts by (None: sorts last)."""

    text: str
    sort: float | str | None = None


@dataclass(frozen=True)
class View:
    """A display table: what every format renders.

    Attributes:
        id: HTML id and file stem.
        title: the heading.
        headers: column headers.
        numeric: per column, whether it is right-aligned.
        rows: cells, one tuple per row, each as long as `headers`.
        notes: sentences printed under the table.
    """

    id: str
    title: str
    headers: tuple[str, ...]
    numeric: tuple[bool, ...]
    rows: tuple[tuple[Cell, ...], ...]
    notes: tuple[str, ...] = ()


def _f(value: float | None, digits: int) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _num(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _ci(point: float, ci: tuple[float, float], digits: int) -> Cell:
    if not math.isfinite(point):
        return Cell("-")
    return Cell(f"{point:.{digits}f} [{_f(ci[0], digits)}, {_f(ci[1], digits)}]", point)


def _steps(steps: int | None) -> Cell:
    return Cell("-") if steps is None else Cell(f"{steps:,}", steps)


def _duration(seconds: float | None) -> Cell:
    if seconds is None:
        return Cell("-")
    if seconds < 120:
        text = f"{seconds:.0f} s"
    elif seconds < 7200:
        text = f"{seconds / 60:.0f} min"
    else:
        text = f"{seconds / 3600:.1f} h"
    return Cell(text, seconds)


def provenance_text(p: Provenance) -> str:
    """The one-line provenance footer."""
    per_seat = "/".join(str(n) for n in p.episodes_per_seat) or "0"
    seeds = ", ".join(p.seeds) or "-"
    parts = [
        f"ahtbench {p.ahtbench_version}",
        f"partner set {p.partner_set_version}",
        f"{p.episodes:,} episodes ({per_seat} per partner and seat)",
        f"evaluation seed{'s' if len(p.seeds) != 1 else ''} {seeds}",
        f"newest run {p.date or '-'}",
        f"results: {', '.join(p.sources)}",
        f"normalized by {', '.join(p.normalizers) or 'no reference (no normalized scores)'}"
        f" and {p.floor or 'no floor (no normalized scores)'}",
    ]
    if p.hidden:
        parts.append(f"{p.hidden} older or other-version submissions not shown")
    return " · ".join(parts)


def ranking_view(lb: Leaderboard) -> View:
    """Rank, name, overall normalized score with CI, IQM, mean return, one column per partner
    category and per layout (normalized scores), tasks covered and episodes."""
    headers = ("#", "entry", "type", "score [95% CI]", "IQM", "return")
    headers += lb.categories + lb.layouts + ("tasks", "episodes")
    numeric = (True, False, False) + (True,) * (len(headers) - 3)
    rows = []
    for r in lb.rows:
        o = r.overall
        cells = [
            Cell(str(r.rank) if r.rank else "-", r.rank),
            Cell(r.name, r.name),
            Cell(ROLE_TEXT.get(r.submission.role, ""), r.submission.role),
            _ci(o.normalized, o.normalized_ci, 2),
            Cell(_f(o.iqm, 2), _num(o.iqm)),
            Cell(_f(o.mean_return, 1), _num(o.mean_return)),
        ]
        for group in (*(r.categories.get(c) for c in lb.categories),):
            cells.append(
                Cell(_f(group.normalized, 2), _num(group.normalized)) if group else Cell("-")
            )
        for group in (r.layouts.get(lay) for lay in lb.layouts):
            cells.append(
                Cell(_f(group.normalized, 2), _num(group.normalized)) if group else Cell("-")
            )
        cells.append(Cell(f"{len(r.tasks)}/{len(lb.tasks)}", len(r.tasks)))
        cells.append(Cell(f"{r.episodes:,}", r.episodes))
        rows.append(tuple(cells))
    p = lb.provenance
    notes = (
        f"score: {stats.SCORE_DEFINITION}; averaged over partners, with its {CI_TEXT} "
        f"({CI_METHOD_TEXT.get(p.ci, p.ci)}; {p.reps} resamples, random_state={p.random_state}"
        "). IQM: interquartile mean of the same scores; return: mean sparse return. Category "
        "and layout columns: normalized score over that group's partners.",
        uninformative_text(lb),
        "reference: one of the reference entries (agents/reference). floor: the "
        f"always-stay agent ({FLOOR_NAME}, whose returns are R_floor) and the random example "
        "agent (agents/examples/random_agent.py), not reference entries. Rank '-': the entry "
        "lacks some of the tasks (partner, layout) shown; pass --layouts or --categories to "
        "compare on common ground. '-' in a cell: no result, or no informative partner in the "
        "group.",
        below_floor_text(lb),
        provenance_text(p),
    )
    return View("ranking", "Ranking", headers, numeric, tuple(rows), tuple(n for n in notes if n))


def uninformative_text(lb: Leaderboard) -> str:
    """The sentence that counts and names the partners left out of normalized scores."""
    left_out = lb.uninformative
    if not left_out:
        return f"Every partner shown is informative (R_ref - R_floor >= {stats.MIN_GAP:g})."
    names = ", ".join(
        f"{t.partner_id} ({_f(t.reference_return - t.floor_return, 0)})" for t in left_out
    )
    return (
        f"Left out of normalized scores: {len(left_out)} of {len(lb.tasks)} partners with "
        f"R_ref - R_floor under {stats.MIN_GAP:g} (in parentheses; '-': no reference or floor "
        f"result): {names}."
    )


def below_floor_text(lb: Leaderboard) -> str:
    """The sentence that names the reference entries not above the floor rows on a layout."""
    below = lb.below_floor()
    if not below:
        return ""
    by_layout: dict[str, list[str]] = {}
    for name, lay in below:
        by_layout.setdefault(lay, []).append(name)
    parts = "; ".join(f"{lay}: {', '.join(names)}" for lay, names in by_layout.items())
    return (
        "Not above both floor rows (they learned nothing there that doing nothing or acting at "
        f"random would not): {parts}."
    )


def paper_view(table: PaperTable) -> View:
    """Rows SP ... BR(H_gamma) (then other submissions): proxy-human return ± SE per layout, the
    seed paper's Table 1 column beside cramped_room, and training cost."""
    headers: list[str] = ["entry"]
    for lay in table.layouts:
        headers.append(f"proxy human, {lay}")
        if lay == PAPER_LAYOUT:
            headers.append(f"{lay}, from the paper (Table 1)")
    headers += ["SP models trained", "env steps", "training wall time"]
    rows = []
    for row in table.rows:
        cells = [Cell(row.label, row.label)]
        for lay in table.layouts:
            res = row.results.get(lay)
            cells.append(Cell(f"{res.mean:.1f} ± {res.se:.1f}", res.mean) if res else Cell("-"))
            if lay == PAPER_LAYOUT:
                cells.append(Cell(row.paper or "-", row.paper))
        cost = row.cost or TrainingCost(None, None, None)
        cells.append(
            Cell("-") if cost.sp_models is None else Cell(str(cost.sp_models), cost.sp_models)
        )
        cells.append(_steps(cost.env_steps))
        cells.append(_duration(cost.wall_s))
        rows.append(tuple(cells))
    n = sorted({r.episodes for row in table.rows for r in row.results.values() if r})
    notes = [
        "proxy human: mean sparse return ± standard error with the held-out behaviour-cloned "
        f"proxy human ({PROXY_HUMAN}/<layout>-v1, BC on the human test split), over "
        f"{'/'.join(map(str, n)) or 'no'} episodes (both seats pooled).",
        "Training cost: self-play agents trained for the entry (the SP entry is one; a best "
        "response's partners count for every entry that uses them), their and the entry's "
        "environment steps and wall-clock time"
        + (f", summed over the {len(table.layouts)} layouts" if len(table.layouts) > 1 else "")
        + "; '-': no manifest in agents/reference.",
    ]
    if PAPER_LAYOUT in table.layouts:
        notes.append(
            "'from the paper': Table 1 of the seed paper (Bansal et al.) as printed there, not "
            "computed by ahtbench; it has no BR(H_gamma) row."
        )
    notes.append(provenance_text(table.provenance))
    return View(
        "paper",
        "Paper-style table: return with the proxy human, and training cost",
        tuple(headers),
        (False,) + (True,) * (len(headers) - 1),
        tuple(rows),
        tuple(notes),
    )


def comparison_view(cmp: Comparison) -> View:
    """Per category and overall: A and B, A - B with its paired bootstrap CI."""
    headers = (
        "category",
        "cells",
        f"return {cmp.a}",
        f"return {cmp.b}",
        "difference [95% CI]",
        f"score {cmp.a}",
        f"score {cmp.b}",
        "score difference [95% CI]",
    )
    rows = []
    for r in cmp.rows:
        ret, norm = r.returns, r.normalized
        rows.append(
            (
                Cell(r.group, r.group),
                Cell(str(ret.n), ret.n),
                Cell(_f(ret.mean_a, 1), _num(ret.mean_a)),
                Cell(_f(ret.mean_b, 1), _num(ret.mean_b)),
                _ci(ret.diff, ret.diff_ci, 1),
                Cell(_f(norm.mean_a, 3), _num(norm.mean_a)),
                Cell(_f(norm.mean_b, 3), _num(norm.mean_b)),
                _ci(norm.diff, norm.diff_ci, 3),
            )
        )
    notes = (
        f"{cmp.a} minus {cmp.b}, paired on the (partner, layout, seat) cells both were evaluated "
        f"on ({', '.join(cmp.layouts)}): mean over cells of each cell's mean return, and of its "
        "normalized score (cell mean - R_floor) / (R_ref - R_floor) of its partner (cells of "
        "uninformative partners left out). CIs: percentile bootstrap "
        f"resampling cells with replacement ({cmp.provenance.reps} resamples, "
        f"random_state={cmp.provenance.random_state}); an interval that excludes 0 is a "
        "difference at the 5% level.",
        provenance_text(cmp.provenance),
    )
    return View(
        "compare",
        f"{cmp.a} vs {cmp.b}",
        headers,
        (False,) + (True,) * 7,
        tuple(rows),
        notes,
    )


# -- terminal, Markdown, LaTeX -----------------------------------------------------------------


def rich_table(view: View):
    """A rich Table with the notes as its caption."""
    from rich import box
    from rich.table import Table

    table = Table(
        title=view.title,
        title_justify="left",
        box=box.SIMPLE_HEAD,
        caption="\n".join(view.notes),
        caption_justify="left",
    )
    for header, numeric in zip(view.headers, view.numeric, strict=True):
        table.add_column(header, justify="right" if numeric else "left")
    for row in view.rows:
        table.add_row(*(escape_rich(c.text) for c in row))
    return table


def escape_rich(text: str) -> str:
    from rich.markup import escape as rich_escape

    return rich_escape(text)


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def markdown_table(view: View, heading: str | None = "##") -> str:
    """A GitHub Markdown table with the notes below it, under a heading of level `heading`
    (None: the title in bold, for pasting into another document)."""
    lines = [f"{heading} {view.title}" if heading else f"**{view.title}**", ""]
    lines.append("| " + " | ".join(_md_cell(h) for h in view.headers) + " |")
    lines.append("|" + "|".join("---:" if n else ":---" for n in view.numeric) + "|")
    for row in view.rows:
        lines.append("| " + " | ".join(_md_cell(c.text) for c in row) + " |")
    lines.append("")
    for note in view.notes:
        lines += [note, ""]
    return "\n".join(lines)


_LATEX = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "±": r"$\pm$",
    "·": r"$\cdot$",
    "−": r"$-$",
}


def latex_escape(text: str) -> str:
    return "".join(_LATEX.get(ch, ch) for ch in text)


def latex_table(view: View) -> str:
    """A booktabs ``table`` environment with the notes as a footnote-size paragraph."""
    spec = "".join("r" if n else "l" for n in view.numeric)
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\footnotesize",
        f"\\caption{{{latex_escape(view.title)}}}",
        f"\\label{{tab:ahtbench-{view.id}}}",
        f"\\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(latex_escape(h) for h in view.headers) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join(latex_escape(c.text) for c in row) + r" \\" for row in view.rows]
    lines += [r"\bottomrule", r"\end{tabular}"]
    if view.notes:
        lines += [r"\par\smallskip", r"\parbox{\linewidth}{\scriptsize"]
        lines += [latex_escape(n) + r"\par" for n in view.notes]
        lines.append("}")
    lines += [r"\end{table}", ""]
    return "\n".join(lines)


# -- CSV ---------------------------------------------------------------------------------------


def _csv_value(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float | np.floating):
        return "" if not math.isfinite(v) else f"{float(v):.6f}"
    return str(v)


def _csv(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([_csv_value(v) for v in row] for row in rows)
    return buf.getvalue()


RANKING_CSV_HEADER = (
    "rank",
    "name",
    "role",
    "kind",
    "fingerprint",
    "group",
    "n_tasks",
    "n_normalized",
    "mean_return",
    "mean_return_lo",
    "mean_return_hi",
    "normalized",
    "normalized_lo",
    "normalized_hi",
    "iqm",
    "iqm_lo",
    "iqm_hi",
    "tasks_covered",
    "tasks_total",
    "episodes",
)


def ranking_csv(lb: Leaderboard) -> str:
    """One row per (entry, group): group is "all", "category:<c>" or "layout:<l>"."""
    rows = []
    for r in lb.rows:
        s = r.submission
        groups = [("all", r.overall)]
        groups += [(f"category:{c}", g) for c, g in r.categories.items()]
        groups += [(f"layout:{lay}", g) for lay, g in r.layouts.items()]
        for name, g in groups:
            rows.append(
                (
                    r.rank,
                    s.name,
                    s.role,
                    s.kind,
                    s.fingerprint,
                    name,
                    g.n_tasks,
                    g.n_normalized,
                    g.mean_return,
                    *g.mean_return_ci,
                    g.normalized,
                    *g.normalized_ci,
                    g.iqm,
                    *g.iqm_ci,
                    len(r.tasks),
                    len(lb.tasks),
                    r.episodes,
                )
            )
    return _csv(RANKING_CSV_HEADER, rows)


CROSSPLAY_CSV_HEADER = (
    "name",
    "role",
    "layout",
    "partner_id",
    "category",
    "mean_return",
    "reference_return",
    "floor_return",
    "informative",
    "normalized",
)


def crossplay_csv(lb: Leaderboard) -> str:
    """One row per (entry, partner on a layout) that the entry played."""
    rows = []
    for r in lb.rows:
        for t in lb.tasks:
            if (t.layout, t.partner_id) not in r.tasks:
                continue
            mean, score = r.tasks[(t.layout, t.partner_id)]
            rows.append(
                (
                    r.name,
                    r.submission.role,
                    t.layout,
                    t.partner_id,
                    t.category,
                    mean,
                    t.reference_return,
                    t.floor_return,
                    int(t.informative),
                    score,
                )
            )
    return _csv(CROSSPLAY_CSV_HEADER, rows)


PAPER_CSV_HEADER = (
    "entry",
    "label",
    "layout",
    "partner_id",
    "mean",
    "se",
    "episodes",
    "paper_table_1",
    "sp_models",
    "env_steps",
    "wall_time_s",
)


def paper_csv(table: PaperTable) -> str:
    """One row per (row of the paper table, layout); training cost per layout."""
    rows = []
    for row in table.rows:
        for lay in table.layouts:
            res = row.results.get(lay)
            cost = row.costs.get(lay) if row.costs else None
            rows.append(
                (
                    row.entry or "",
                    row.label,
                    lay,
                    res.partner_id if res else "",
                    res.mean if res else None,
                    res.se if res else None,
                    res.episodes if res else None,
                    row.paper if lay == PAPER_LAYOUT else None,
                    cost.sp_models if cost else None,
                    cost.env_steps if cost else None,
                    cost.wall_s if cost else None,
                )
            )
    return _csv(PAPER_CSV_HEADER, rows)


COMPARISON_CSV_HEADER = (
    "group",
    "a",
    "b",
    "cells",
    "return_a",
    "return_b",
    "return_diff",
    "return_diff_lo",
    "return_diff_hi",
    "normalized_cells",
    "normalized_a",
    "normalized_b",
    "normalized_diff",
    "normalized_diff_lo",
    "normalized_diff_hi",
)


def comparison_csv(cmp: Comparison) -> str:
    rows = [
        (
            r.group,
            cmp.a,
            cmp.b,
            r.returns.n,
            r.returns.mean_a,
            r.returns.mean_b,
            r.returns.diff,
            *r.returns.diff_ci,
            r.normalized.n,
            r.normalized.mean_a,
            r.normalized.mean_b,
            r.normalized.diff,
            *r.normalized.diff_ci,
        )
        for r in cmp.rows
    ]
    return _csv(COMPARISON_CSV_HEADER, rows)


# -- plots -------------------------------------------------------------------------------------


def category_chart(lb: Leaderboard, standalone: bool = True) -> str:
    """Bars: each entry's normalized score per partner category and overall, with CIs."""
    groups = [*lb.categories, "all"]
    series = []
    for r in lb.rows:
        stats = [r.categories.get(c) for c in lb.categories] + [r.overall]
        series.append(
            plots.BarSeries(
                r.name,
                [g.normalized if g else math.nan for g in stats],
                [g.normalized_ci[0] if g else math.nan for g in stats],
                [g.normalized_ci[1] if g else math.nan for g in stats],
            )
        )
    return plots.bar_chart(
        "Normalized score by partner category (95% CI)",
        groups,
        series,
        "normalized score",
        y_max=1.0,  # raised where a score is above 1
        standalone=standalone,
    )


def crossplay_heatmap(lb: Leaderboard, layout: str, standalone: bool = True) -> str:
    """Entries x partners on one layout: colour = normalized score, number = mean return."""
    tasks = [t for t in lb.tasks if t.layout == layout]
    colours = np.full((len(lb.rows), len(tasks)), np.nan)
    labels, tips = [], []
    for i, r in enumerate(lb.rows):
        row_labels, row_tips = [], []
        for j, t in enumerate(tasks):
            got = r.tasks.get((t.layout, t.partner_id))
            if got is None:
                row_labels.append("")
                row_tips.append(f"{r.name} with {t.partner_id}: not evaluated")
                continue
            mean, score = got
            colours[i, j] = score
            row_labels.append(f"{mean:.0f}")
            row_tips.append(
                f"{r.name} with {t.partner_id}: mean return {mean:.1f}, normalized "
                f"{_f(score, 3)} (reference {_f(t.reference_return, 1)}, floor "
                f"{_f(t.floor_return, 1)})"
            )
        labels.append(row_labels)
        tips.append(row_tips)
    return plots.heatmap(
        f"Cross-play on {layout}: mean return (colour: normalized score)",
        [r.name for r in lb.rows],
        [t.partner_id.split("/")[0] for t in tasks],
        colours,
        labels,
        tips,
        legend="normalized score (grey: none or uninformative)",
        standalone=standalone,
    )


def curves_chart(layout: str, curves: Sequence[Curve], standalone: bool = True) -> str:
    return plots.line_chart(
        f"Learning curves on {layout}",
        [plots.LineSeries(c.label, c.env_steps, c.episode_return) for c in curves],
        "environment steps",
        "training return",
        standalone=standalone,
    )


def plot_files(lb: Leaderboard, curves: dict[str, Sequence[Curve]]) -> dict[str, str]:
    """File name (under plots/) -> standalone SVG."""
    files = {"categories.svg": category_chart(lb)}
    for lay in lb.layouts:
        files[f"crossplay-{lay}.svg"] = crossplay_heatmap(lb, lay)
    for lay, cs in curves.items():
        files[f"curves-{lay}.svg"] = curves_chart(lay, cs)
    return files


# -- HTML --------------------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5rem auto;max-width:1400px;padding:0 1rem;
color:#222}
h1{margin-bottom:.2rem}
.provenance,.note{color:#555;font-size:.85rem;max-width:70rem}
.scroll{overflow-x:auto}
table{border-collapse:collapse;font-size:.85rem;margin:.5rem 0}
th,td{padding:.25rem .5rem;border-bottom:1px solid #ddd;white-space:nowrap}
th{background:#f3f3f3;cursor:pointer;user-select:none;position:sticky;top:0}
th[aria-sort=ascending]::after{content:" \\25B2"}
th[aria-sort=descending]::after{content:" \\25BC"}
td.num,th.num{text-align:right}
tr.reference td{background:#f5f9ff}
tr.floor td{background:#f7f7f7;color:#555}
figure{margin:1rem 0}
"""

# Sorts a table by a column on a click on its header (numbers by value, text alphabetically,
# empty cells last); `#sort=<table id>:<column>:<asc|desc>` in the URL sorts on load.
_JS = """
(function () {
  function key(cell) {
    var v = cell.getAttribute('data-sort');
    if (v === null || v === '') return null;
    var n = Number(v);
    return isNaN(n) ? v.toLowerCase() : n;
  }
  function sortTable(table, col, dir) {
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = key(a.cells[col]), y = key(b.cells[col]);
      if (x === null || y === null) return (x === null) - (y === null);
      return (x < y ? -1 : x > y ? 1 : 0) * (dir === 'ascending' ? 1 : -1);
    });
    rows.forEach(function (r) { body.appendChild(r); });
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, i) {
      if (i === col) th.setAttribute('aria-sort', dir); else th.removeAttribute('aria-sort');
    });
  }
  var tables = document.querySelectorAll('table.sortable');
  Array.prototype.forEach.call(tables, function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, col) {
      th.addEventListener('click', function () {
        var now = th.getAttribute('aria-sort');
        sortTable(table, col, now === 'descending' ? 'ascending' : 'descending');
      });
    });
    table.setAttribute('data-sortable', 'ready');
  });
  var m = /^#sort=([\\w-]+):(\\d+):(asc|desc)$/.exec(location.hash);
  var target = m && document.getElementById(m[1]);
  if (target) sortTable(target, Number(m[2]), m[3] === 'asc' ? 'ascending' : 'descending');
})();
"""


def html_table(view: View) -> str:
    """A sortable HTML table (cells carry ``data-sort``), its notes below."""
    out = [f'<div class="scroll"><table id="{escape(view.id)}" class="sortable">', "<thead><tr>"]
    for header, numeric in zip(view.headers, view.numeric, strict=True):
        cls = ' class="num"' if numeric else ""
        out.append(f'<th scope="col"{cls}>{escape(header)}</th>')
    out.append("</tr></thead>")
    out.append("<tbody>")
    for row in view.rows:
        role = row[2].text if view.id == "ranking" and len(row) > 2 else ""
        out.append(f'<tr class="{role}">' if role in ROLE_TEXT.values() else "<tr>")
        for cell, numeric in zip(row, view.numeric, strict=True):
            sort = "" if cell.sort is None else str(cell.sort)
            cls = ' class="num"' if numeric else ""
            out.append(f'<td{cls} data-sort="{escape(sort)}">{escape(cell.text)}</td>')
        out.append("</tr>")
    out.append("</tbody></table></div>")
    out += [f'<p class="note">{escape(n)}</p>' for n in view.notes]
    return "\n".join(out)


def html_page(
    title: str, sections: Sequence[tuple[str, str, str]], footer: str, subtitle: str = ""
) -> str:
    """A self-contained page: no external resources, so it opens from disk.

    Args:
        sections: (id, heading, HTML body) in order.
        footer: the provenance line at the bottom.
    """
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{escape(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<header><h1>{escape(title)}</h1>",
        f'<p class="provenance">{escape(subtitle)}</p></header>' if subtitle else "</header>",
        "<main>",
    ]
    for sid, heading, body in sections:
        out += [f'<section id="{escape(sid)}">', f"<h2>{escape(heading)}</h2>", body, "</section>"]
    out += [
        "</main>",
        f'<footer><p class="provenance">{escape(footer)}</p></footer>',
        f"<script>{_JS}</script>",
        "</body>",
        "</html>",
        "",
    ]
    return "\n".join(out)


def _figure(svg: str, caption: str) -> str:
    return f'<figure>{svg}<figcaption class="note">{escape(caption)}</figcaption></figure>'


def leaderboard_html(lb: Leaderboard, paper: PaperTable, curves: dict[str, Sequence[Curve]]) -> str:
    """The leaderboard page: ranking, category chart, paper-style table, cross-play heatmaps and
    learning curves, all inline."""
    sections = [
        ("ranking-section", "Ranking", html_table(ranking_view(lb))),
        (
            "categories",
            "Normalized score by partner category",
            _figure(
                category_chart(lb, standalone=False),
                f"Bars: normalized score; whiskers: {CI_TEXT}. Hover a bar for its numbers.",
            ),
        ),
        ("paper-section", "Paper-style table", html_table(paper_view(paper))),
        (
            "crossplay",
            "Cross-play: entries × partners",
            "\n".join(
                _figure(
                    crossplay_heatmap(lb, lay, standalone=False),
                    "Numbers: mean return with the partner (both seats); colour: normalized "
                    "score; grey: no reference return or not evaluated.",
                )
                for lay in lb.layouts
            ),
        ),
        (
            "curves",
            "Learning curves of the reference entries",
            "\n".join(
                _figure(
                    curves_chart(lay, cs, standalone=False),
                    "Mean sparse return of the "
                    "training episodes finished in each PPO update (agents/reference).",
                )
                for lay, cs in curves.items()
            )
            or '<p class="note">No learning curves in agents/reference yet.</p>',
        ),
    ]
    subtitle = (
        "Agents ranked by their normalized score with held-out, human-like partners in "
        "Overcooked; click a column header to sort."
    )
    return html_page("ahtbench leaderboard", sections, provenance_text(lb.provenance), subtitle)


# -- documents and files -----------------------------------------------------------------------


def leaderboard_markdown(
    lb: Leaderboard,
    paper: PaperTable,
    plots_dir: str | None = None,
    curves: dict[str, Sequence[Curve]] | None = None,
) -> str:
    """The whole leaderboard as one Markdown document (with images when `plots_dir` is given)."""
    parts = ["# ahtbench leaderboard", "", provenance_text(lb.provenance), ""]
    parts.append(markdown_table(ranking_view(lb)))
    if plots_dir is not None:
        parts += [f"![Normalized score by partner category]({plots_dir}/categories.svg)", ""]
    parts.append(markdown_table(paper_view(paper)))
    if plots_dir is not None:
        parts += ["## Cross-play", "", "Numbers per partner: `crossplay.csv`.", ""]
        parts += [f"![Cross-play on {lay}]({plots_dir}/crossplay-{lay}.svg)" for lay in lb.layouts]
        parts.append("")
        if curves:
            parts += ["## Learning curves", ""]
            parts += [
                f"![Learning curves on {lay}]({plots_dir}/curves-{lay}.svg)" for lay in curves
            ]
            parts.append("")
    return "\n".join(parts).rstrip("\n") + "\n"


def leaderboard_latex(lb: Leaderboard, paper: PaperTable) -> str:
    return "% Generated by `ahtbench leaderboard --format latex`.\n" + "\n".join(
        latex_table(v) for v in (ranking_view(lb), paper_view(paper))
    )


def leaderboard_files(
    lb: Leaderboard,
    paper: PaperTable,
    curves: dict[str, Sequence[Curve]],
    formats: Sequence[str],
) -> dict[str, str]:
    """Relative file name -> text, for `write_outputs` (terminal output is not a file)."""
    files: dict[str, str] = {}
    if "md" in formats:
        files["leaderboard.md"] = leaderboard_markdown(lb, paper, "plots", curves)
        files |= {f"plots/{k}": v for k, v in plot_files(lb, curves).items()}
    if "csv" in formats:
        files["leaderboard.csv"] = ranking_csv(lb)
        files["crossplay.csv"] = crossplay_csv(lb)
        files["paper.csv"] = paper_csv(paper)
    if "latex" in formats:
        files["leaderboard.tex"] = leaderboard_latex(lb, paper)
    if "html" in formats:
        files["index.html"] = leaderboard_html(lb, paper, curves)
    return files


def single_view_files(view: View, csv_text: str, formats: Sequence[str]) -> dict[str, str]:
    """Files for one table (the paper table or a comparison): <id>.md/.csv/.tex/.html."""
    files = {}
    if "md" in formats:
        files[f"{view.id}.md"] = markdown_table(view, heading=None)
    if "csv" in formats:
        files[f"{view.id}.csv"] = csv_text
    if "latex" in formats:
        files[f"{view.id}.tex"] = latex_table(view)
    if "html" in formats:
        files[f"{view.id}.html"] = html_page(
            view.title, [(view.id + "-section", view.title, html_table(view))], view.notes[-1]
        )
    return files


def write_outputs(files: dict[str, str], out_dir: Path) -> list[Path]:
    """Write `files` under `out_dir` (creating folders); returns the paths written."""
    written = []
    for name, text in files.items():
        path = out_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written
