"""The leaderboard's plots as plain SVG: category bars, cross-play heatmaps, learning curves."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ahtbench.leaderboard import plots
from ahtbench.leaderboard.paper import Curve
from ahtbench.leaderboard.ranking import Leaderboard
from ahtbench.leaderboard.views import _f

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
