"""Views as terminal (rich), Markdown and LaTeX tables, and the data as tidy CSV exports with
full-precision numbers, one value per column."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence

import numpy as np

from ahtbench.leaderboard.compare import Comparison
from ahtbench.leaderboard.paper import PAPER_LAYOUT, PaperTable
from ahtbench.leaderboard.ranking import Leaderboard
from ahtbench.leaderboard.views import View, chain_verdict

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
    "training_seed",
    "partner_id",
    "mean",
    "se",
    "episodes",
    "paper_table_1",
    "sp_models",
    "env_steps",
    "wall_time_s",
    "train_fit_mean",
    "train_fit_se",
    "carroll_published",
)


def paper_csv(table: PaperTable) -> str:
    """One row per (row of the paper table, layout, training seed); training cost per layout.

    A reference entry has a row per stored training seed (its mean ± SE over episodes) and a
    row with training_seed ``mean`` (the table's figure: the mean over seeds ± the SE across
    them); other rows have an empty training_seed."""
    rows = []
    for row in table.rows:
        for lay in table.layouts:
            res = row.results.get(lay)
            cost = row.costs.get(lay) if row.costs else None
            found = [(str(k), r) for k, r in row.seeds.get(lay, {}).items()]
            found += [("mean" if row.entry and res else "", res)]
            fit = row.fit.get(lay)
            for seed, r in found:
                whole = seed in ("mean", "")  # the train fit is given over seeds, as the table
                rows.append(
                    (
                        row.entry or "",
                        row.label,
                        lay,
                        seed,
                        r.partner_id if r else "",
                        r.mean if r else None,
                        r.se if r else None,
                        r.episodes if r else None,
                        row.paper if lay == PAPER_LAYOUT else None,
                        cost.sp_models if cost else None,
                        cost.env_steps if cost else None,
                        cost.wall_s if cost else None,
                        fit.mean if fit and whole else None,
                        fit.se if fit and whole else None,
                        row.published.get(lay) if whole else None,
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


CHAIN_CSV_HEADER = (
    "earlier",
    "later",
    "cells",
    "normalized_diff",
    "normalized_diff_lo",
    "normalized_diff_hi",
    "return_diff",
    "return_diff_lo",
    "return_diff_hi",
    "verdict",
)


def chain_csv(chain: Sequence[Comparison]) -> str:
    """One row per consecutive pair of the ordering: later minus earlier (see `chain_view`)."""
    rows = []
    for cmp in chain:
        every = cmp.overall
        rows.append(
            (
                cmp.b,
                cmp.a,
                every.returns.n,
                every.normalized.diff,
                *every.normalized.diff_ci,
                every.returns.diff,
                *every.returns.diff_ci,
                chain_verdict(every.normalized),
            )
        )
    return _csv(CHAIN_CSV_HEADER, rows)
