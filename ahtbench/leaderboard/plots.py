"""Plain SVG charts (bars with intervals, heatmaps, line charts) written as text, no plotting
library: deterministic output that a browser or GitHub shows as it is.

Every chart is a function of its data returning one ``<svg>`` element as a string. Values that
are NaN are drawn as gaps (no bar, a grey cell, a break in the line). Each mark carries a
``<title>`` with its exact value, which browsers show on hover.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

import numpy as np

PALETTE = (
    "#4c72b0",
    "#dd8452",
    "#55a868",
    "#c44e52",
    "#8172b3",
    "#937860",
    "#da8bc3",
    "#8c8c8c",
    "#ccb974",
    "#64b5cd",
)
MISSING = "#e5e5e5"
FONT = "font-family:sans-serif;font-size:11px"
SVG_NS = "http://www.w3.org/2000/svg"


def colour(i: int) -> str:
    """The i-th series colour (the palette repeats after 10)."""
    return PALETTE[i % len(PALETTE)]


def _n(x: float) -> str:
    """A coordinate as short, stable text."""
    return f"{x:.1f}".rstrip("0").rstrip(".") if math.isfinite(x) else "0"


def _svg(width: float, height: float, body: list[str], label: str, standalone: bool) -> str:
    ns = f' xmlns="{SVG_NS}"' if standalone else ""
    return (
        f'<svg{ns} width="{_n(width)}" height="{_n(height)}" '
        f'viewBox="0 0 {_n(width)} {_n(height)}" role="img" aria-label="{escape(label)}" '
        f'style="{FONT}">\n' + "\n".join(body) + "\n</svg>\n"
    )


def _text(x: float, y: float, text: str, anchor: str = "start", extra: str = "") -> str:
    return f'<text x="{_n(x)}" y="{_n(y)}" text-anchor="{anchor}"{extra}>{escape(text)}</text>'


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """Round tick values covering [lo, hi] with about n steps of 1, 2 or 5 times a power of 10."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / n
    power = 10 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw)
    start = math.floor(lo / step) * step
    ticks = []
    t = start
    while t < hi + step * 0.999:
        ticks.append(round(t, 10))
        t += step
    return ticks


def _y_label(label: str, middle: float) -> str:
    """The y axis title, rotated, centred on the plot's height."""
    return _text(12, middle, label, "middle", f' transform="rotate(-90 12 {_n(middle)})"')


def _y_grid(ticks, y, left: float, right: float) -> list[str]:
    """A horizontal grid line and a label at each y tick."""
    out = []
    for t in ticks:
        out.append(
            f'<line class="grid" x1="{_n(left)}" x2="{_n(right)}" '
            f'y1="{_n(y(t))}" y2="{_n(y(t))}" stroke="#ddd"/>'
        )
        out.append(_text(left - 4, y(t) + 4, _tick_label(t), "end"))
    return out


def _tick_label(v: float) -> str:
    if abs(v) >= 1e6:
        return f"{v / 1e6:g}M"
    if abs(v) >= 1e3:
        return f"{v / 1e3:g}k"
    return f"{v:g}"


def _legend(names: Sequence[str], x: float, y: float) -> list[str]:
    out = []
    for i, name in enumerate(names):
        yy = y + 16 * i
        out.append(
            f'<rect class="legend" x="{_n(x)}" y="{_n(yy - 9)}" width="10" height="10" '
            f'fill="{colour(i)}"/>'
        )
        out.append(_text(x + 14, yy, name))
    return out


@dataclass(frozen=True)
class BarSeries:
    """One series of a grouped bar chart: a value and its interval per group (NaN: no bar)."""

    name: str
    values: Sequence[float]
    lo: Sequence[float]
    hi: Sequence[float]


def bar_chart(
    title: str,
    groups: Sequence[str],
    series: Sequence[BarSeries],
    y_label: str,
    y_max: float | None = None,
    standalone: bool = True,
) -> str:
    """Grouped bars with interval whiskers: one group per x label, one bar per series.

    Args:
        groups: x labels (G).
        series: S series of G values each, with their interval bounds.
        y_max: top of the axis (default, and where a value or bound is above it: the largest
            one, rounded up); the axis reaches below 0 where a value or bound is negative.
    """
    bar_w, gap, left, top, plot_h = 14.0, 20.0, 48.0, 28.0, 200.0
    group_w = max(len(series) * bar_w + gap, 76.0)
    legend_w = 34 + 7 * max((len(s.name) for s in series), default=4)
    width = max(left + group_w * len(groups) + legend_w, 12 + 7 * len(title))
    height = top + plot_h + 40
    finite = [v for s in series for v in (*s.values, *s.hi) if math.isfinite(v)]
    top_value = y_max if y_max is not None else max(finite, default=1.0)
    top_value = max(top_value, *finite) if finite else top_value
    low_value = min([0.0, *(v for s in series for v in (*s.values, *s.lo) if math.isfinite(v))])
    ticks = nice_ticks(low_value, top_value if top_value > 0 else 1.0, 4)
    y_bottom, y_top = ticks[0], ticks[-1]

    def y(v: float) -> float:
        return top + plot_h * (y_top - v) / (y_top - y_bottom)

    body = [_text(left, 16, title, extra=' font-weight="bold"')]
    body += _y_grid(ticks, y, left, left + group_w * len(groups))
    body.append(_y_label(y_label, top + plot_h / 2))
    for g, group in enumerate(groups):
        x0 = left + g * group_w + (group_w - len(series) * bar_w) / 2
        body.append(_text(left + (g + 0.5) * group_w, top + plot_h + 16, group, "middle"))
        for i, s in enumerate(series):
            v, lo, hi = s.values[g], s.lo[g], s.hi[g]
            if not math.isfinite(v):
                continue
            x = x0 + i * bar_w
            tip = f"{s.name}, {group}: {v:.3f}"
            if math.isfinite(lo) and math.isfinite(hi):
                tip += f" [{lo:.3f}, {hi:.3f}]"
            body.append(
                f'<rect class="bar" x="{_n(x + 1)}" y="{_n(y(max(v, 0)))}" '
                f'width="{_n(bar_w - 2)}" height="{_n(abs(y(0) - y(v)))}" '
                f'fill="{colour(i)}"><title>{escape(tip)}</title></rect>'
            )
            if math.isfinite(lo) and math.isfinite(hi):
                cx = x + bar_w / 2
                body.append(
                    f'<path class="ci" d="M{_n(cx)} {_n(y(lo))}V{_n(y(hi))}'
                    f"M{_n(cx - 3)} {_n(y(lo))}H{_n(cx + 3)}M{_n(cx - 3)} {_n(y(hi))}"
                    f'H{_n(cx + 3)}" stroke="#222" fill="none"/>'
                )
    body.append(
        f'<line class="axis" x1="{_n(left)}" x2="{_n(left + group_w * len(groups))}" '
        f'y1="{_n(y(0))}" y2="{_n(y(0))}" stroke="#444"/>'
    )
    body += _legend([s.name for s in series], left + group_w * len(groups) + 12, top + 8)
    return _svg(width, height, body, title, standalone)


def _blend(a: str, b: str, t: float) -> str:
    ca = np.array([int(a[i : i + 2], 16) for i in (1, 3, 5)], np.float64)
    cb = np.array([int(b[i : i + 2], 16) for i in (1, 3, 5)], np.float64)
    c = np.rint(ca + (cb - ca) * min(max(t, 0.0), 1.0)).astype(int)
    return "#" + "".join(f"{v:02x}" for v in c)


LOW, HIGH = "#f7fbff", "#08306b"


def heatmap(
    title: str,
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    colour_values: np.ndarray,
    labels: Sequence[Sequence[str]],
    tips: Sequence[Sequence[str]],
    vmin: float = 0.0,
    vmax: float = 1.0,
    legend: str = "",
    standalone: bool = True,
) -> str:
    """A matrix of coloured cells (NaN: grey), each with a short label and a tooltip.

    Args:
        colour_values: (R, C) float; colour goes from LOW at vmin to HIGH at vmax (values
            beyond take the end colours).
        labels: R x C short texts drawn in the cells.
        tips: R x C tooltips.
    """
    values = np.asarray(colour_values, np.float64)
    n_rows, n_cols = values.shape
    cell_w, cell_h = 34.0, 20.0
    left = 16 + 7.5 * max((len(r) for r in row_labels), default=4)
    top = 34 + 5.6 * max((len(c) for c in col_labels), default=4)
    width = max(left + cell_w * n_cols + 20, 16 + 7 * len(title), left + 150 + 6.5 * len(legend))
    height = top + cell_h * n_rows + 44
    body = [_text(8, 16, title, extra=' font-weight="bold"')]
    for j, label in enumerate(col_labels):
        x = left + (j + 0.5) * cell_w
        body.append(
            _text(x, top - 6, label, extra=f' transform="rotate(-55 {_n(x)} {_n(top - 6)})"')
        )
    for i, row in enumerate(row_labels):
        yy = top + i * cell_h
        body.append(_text(left - 6, yy + 14, row, "end"))
        for j in range(n_cols):
            v = values[i, j]
            t = min(max((v - vmin) / (vmax - vmin), 0.0), 1.0) if vmax > vmin else 0.0
            fill = _blend(LOW, HIGH, t) if math.isfinite(v) else MISSING
            ink = "#fff" if math.isfinite(v) and t > 0.55 else "#222"
            x = left + j * cell_w
            body.append(
                f'<rect class="cell" x="{_n(x)}" y="{_n(yy)}" width="{_n(cell_w - 1)}" '
                f'height="{_n(cell_h - 1)}" fill="{fill}">'
                f"<title>{escape(tips[i][j])}</title></rect>"
            )
            body.append(_text(x + cell_w / 2, yy + 14, labels[i][j], "middle", f' fill="{ink}"'))
    scale_y = top + cell_h * n_rows + 14
    for k in range(11):
        body.append(
            f'<rect class="scale" x="{_n(left + 12 * k)}" y="{_n(scale_y)}" width="12" '
            f'height="10" fill="{_blend(LOW, HIGH, k / 10)}"/>'
        )
    body.append(_text(left - 4, scale_y + 9, f"{vmin:g}", "end"))
    body.append(_text(left + 136, scale_y + 9, f"{vmax:g}  {legend}"))
    return _svg(width, height, body, title, standalone)


@dataclass(frozen=True)
class LineSeries:
    """One line: y over x (NaN breaks the line)."""

    name: str
    x: Sequence[float]
    y: Sequence[float]


def line_chart(
    title: str,
    series: Sequence[LineSeries],
    x_label: str,
    y_label: str,
    standalone: bool = True,
) -> str:
    """Lines over a shared x axis from 0, with a legend."""
    left, top, plot_w, plot_h = 52.0, 28.0, 360.0, 200.0
    legend_w = 34 + 7 * max((len(s.name) for s in series), default=4)
    width = max(left + plot_w + legend_w + 12, 12 + 7 * len(title))
    height = top + plot_h + 44
    xs = [v for s in series for v in s.x if math.isfinite(v)]
    ys = [v for s in series for v in s.y if math.isfinite(v)]
    x_ticks = nice_ticks(0.0, max(xs, default=1.0) or 1.0, 4)
    y_ticks = nice_ticks(min(0.0, min(ys, default=0.0)), max(ys, default=1.0) or 1.0, 4)

    def px(v: float) -> float:
        return left + plot_w * (v - x_ticks[0]) / (x_ticks[-1] - x_ticks[0])

    def py(v: float) -> float:
        return top + plot_h * (1 - (v - y_ticks[0]) / (y_ticks[-1] - y_ticks[0]))

    body = [_text(left, 16, title, extra=' font-weight="bold"')]
    body += _y_grid(y_ticks, py, left, left + plot_w)
    for t in x_ticks:
        body.append(_text(px(t), top + plot_h + 15, _tick_label(t), "middle"))
    body.append(_text(left + plot_w / 2, top + plot_h + 34, x_label, "middle"))
    body.append(_y_label(y_label, top + plot_h / 2))
    for i, s in enumerate(series):
        parts, pen_down = [], False
        for x, yv in zip(s.x, s.y, strict=True):
            if not (math.isfinite(x) and math.isfinite(yv)):
                pen_down = False
                continue
            parts.append(f"{'L' if pen_down else 'M'}{_n(px(x))} {_n(py(yv))}")
            pen_down = True
        body.append(
            f'<path class="line" d="{"".join(parts)}" stroke="{colour(i)}" stroke-width="1.6" '
            f'fill="none"><title>{escape(s.name)}</title></path>'
        )
    body.append(
        f'<path class="axis" d="M{_n(left)} {_n(top)}V{_n(top + plot_h)}H{_n(left + plot_w)}" '
        'stroke="#444" fill="none"/>'
    )
    body += _legend([s.name for s in series], left + plot_w + 16, top + 8)
    return _svg(width, height, body, title, standalone)
