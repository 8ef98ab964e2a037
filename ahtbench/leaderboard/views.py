"""Display tables (`View`): the leaderboard's data as rows of cells and notes, built once and
rendered by every format, so the terminal, Markdown, LaTeX and HTML tables always agree."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ahtbench import stats
from ahtbench.evaluate.references import FLOOR
from ahtbench.leaderboard.compare import Comparison
from ahtbench.leaderboard.paper import (
    CARROLL_PUBLISHED,
    PAPER_LAYOUT,
    PROXY_HUMAN,
    PaperRow,
    PaperTable,
    ProxyHumanResult,
    TrainFit,
    TrainingCost,
)
from ahtbench.leaderboard.ranking import Leaderboard, Provenance
from ahtbench.leaderboard.results import FLOOR_ROLE, REFERENCE
from ahtbench.train.entries import TRAINING_SEEDS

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
    if value is None or not math.isfinite(value):
        return "-"
    text = f"{value:.{digits}f}"
    # a value that rounds to zero is shown as 0, whatever its sign (the floor's own score is
    # zero up to float rounding)
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def _num(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _ci(point: float, ci: tuple[float, float], digits: int) -> Cell:
    if not math.isfinite(point):
        return Cell("-")
    return Cell(f"{_f(point, digits)} [{_f(ci[0], digits)}, {_f(ci[1], digits)}]", point)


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
    parts.extend(p.notes)
    return " · ".join(parts)


def ranking_view(lb: Leaderboard) -> View:
    """Rank, name, overall normalized score with CI, IQM, mean return, one column per partner
    category and per layout (normalized scores), tasks covered and episodes."""
    headers = ("#", "entry", "type", "score [95% CI]", "IQM", "return")
    with_people = any(r.human for r in lb.rows)
    headers += ("human [95% CI] (n)",) if with_people else ()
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
        if with_people:
            cells.append(_human_cell(r.human))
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
        HUMAN_TEXT if with_people else "",
        provenance_text(p),
    )
    return View("ranking", "Ranking", headers, numeric, tuple(rows), tuple(n for n in notes if n))


HUMAN_TEXT = (
    "human: mean return of the entry's complete 400-step games with people in `ahtbench serve` "
    "(partner human:<study>, all studies pooled), its 95% bootstrap CI over games and the "
    "number of games n; not part of any score."
)


def _human_cell(human: tuple[int, float, float, float] | None) -> Cell:
    if human is None:
        return Cell("-")
    n, mean, low, high = human
    return Cell(f"{mean:.1f} [{low:.1f}, {high:.1f}] ({n})", mean)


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
        "Not above every floor row (on that layout they learned nothing that doing nothing or "
        f"acting at random would not): {parts}."
    )


def _proxy_human_text(row: PaperRow, res: ProxyHumanResult) -> str:
    text = f"{res.mean:.1f} ± {res.se:.1f}"
    if row.entry and res.training_seeds != TRAINING_SEEDS:
        many = len(res.training_seeds) > 1
        text += f" (seed{'s' if many else ''} {', '.join(map(str, res.training_seeds))})"
    return text


def _train_fit_text(fit: TrainFit) -> str:
    text = f"{fit.mean:.1f} ± {fit.se:.1f}"
    if fit.by_speed:
        text += " (" + ", ".join(f"p={p:g}: {m:.1f}" for p, m in fit.by_speed) + ")"
    if fit.training_seeds != TRAINING_SEEDS:
        many = len(fit.training_seeds) > 1
        text += f" (seed{'s' if many else ''} {', '.join(map(str, fit.training_seeds))})"
    return text


def paper_view(table: PaperTable) -> View:
    """Rows SP ... BR(H_gamma) (then other submissions): proxy-human return ± SE per layout, the
    seed paper's Table 1 column beside cramped_room, and training cost."""
    headers: list[str] = ["entry"]
    for lay in table.layouts:
        headers.append(f"proxy human, {lay}")
        if lay == PAPER_LAYOUT:
            headers.append(f"{lay}, from the paper (Table 1)")
        headers.append(f"with its training partners, {lay}")
        headers.append(f"Carroll et al. (published), {lay}")
    headers += ["SP models trained", "env steps", "training wall time"]
    rows = []
    for row in table.rows:
        cells = [Cell(row.label, row.label)]
        for lay in table.layouts:
            res = row.results.get(lay)
            cells.append(Cell(_proxy_human_text(row, res), res.mean) if res else Cell("-"))
            if lay == PAPER_LAYOUT:
                cells.append(Cell(row.paper or "-", row.paper))
            fit = row.fit.get(lay)
            cells.append(Cell(_train_fit_text(fit), fit.mean) if fit else Cell("-"))
            published = row.published.get(lay)
            cells.append(Cell(f"{published:.1f}", published) if published else Cell("-"))
        cost = row.cost or TrainingCost(None, None, None)
        cells.append(
            Cell("-") if cost.sp_models is None else Cell(str(cost.sp_models), cost.sp_models)
        )
        cells.append(_steps(cost.env_steps))
        cells.append(_duration(cost.wall_s))
        rows.append(tuple(cells))
    per_checkpoint = [r for row in table.rows for r in row.results.values() if r and not row.entry]
    per_checkpoint += [r for row in table.rows for by in row.seeds.values() for r in by.values()]
    n = sorted({r.episodes for r in per_checkpoint})
    seeds = ", ".join(map(str, TRAINING_SEEDS))
    notes = [
        "proxy human: mean sparse return with the held-out behaviour-cloned proxy human "
        f"({PROXY_HUMAN}/<layout>-v1, BC on the human test split), over "
        f"{'/'.join(map(str, n)) or 'no'} episodes per checkpoint (both seats pooled).",
        f"Reference entries: the mean over training seeds {seeds} of each seed's mean ± the "
        f"standard error across the {len(TRAINING_SEEDS)} seeds; '(seed 0)': only seed 0 is "
        "trained on that layout, ± the standard error over its episodes. Other rows: ± the "
        "standard error over episodes.",
        "Training cost: self-play agents trained for the entry (the SP entry is one; a best "
        "response's partners count for every entry that uses them), their and the entry's "
        "environment steps and wall-clock time, for training seed 0 (another seed of a best "
        "response reuses the population)"
        + (f", summed over the {len(table.layouts)} layouts" if len(table.layouts) > 1 else "")
        + "; '-': no manifest in agents/reference.",
    ]
    if PAPER_LAYOUT in table.layouts:
        notes.append(
            "'from the paper': Table 1 of the seed paper (Bansal et al.) as printed there, not "
            "computed by ahtbench; it has no BR(H_gamma) row."
        )
    notes.append(
        "'with its training partners': mean sparse return with the entry's own train-visible "
        "training partners (SP: itself; BR(H_speed): its partner at each speed, shown as "
        "p=<speed>), played with the evaluator's seeds and episodes, every partner weighted "
        "alike, over training seeds as above ('-': not stored; `ahtbench leaderboard --refresh` "
        "stores it where the partners' weights are on the machine)."
    )
    notes.append(
        "'Carroll et al. (published)': SP and PPO_BC returns as published by Carroll et al. "
        "(2019), both seats over 5 seeds, with their proxy human, not ours ("
        + "; ".join(f"{key}: {source}" for key, (source, _) in CARROLL_PUBLISHED.items())
        + "); not computed by ahtbench."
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


def _seed_means(paper: PaperTable) -> dict[str, ProxyHumanResult]:
    """Label -> an entry's proxy-human result over its training seeds on the table's layout."""
    (layout,) = paper.layouts
    return {r.label: r.results[layout] for r in paper.rows if r.entry and r.results.get(layout)}


def chain_verdict(diff: stats.PairedDifference) -> str:
    """'holds' where the 95% CI of later minus earlier is above 0, 'reversed' below 0, else
    'not resolved'."""
    lo, hi = diff.diff_ci
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "-"
    return "holds" if lo > 0 else "reversed" if hi < 0 else "not resolved"


def chain_view(chain: Sequence[Comparison], paper: PaperTable | None = None) -> View:
    """One row per consecutive pair of an ordering A < B < C ...: the later minus the earlier
    over every shared cell (score and return), with paired bootstrap CIs, and whether the
    ordering holds. With `paper` (the paper-style table of the chain's one layout), also the
    difference of the entries' proxy-human means over training seeds ± its SE."""
    headers = (
        "ordering",
        "cells",
        "score difference [95% CI]",
        "return difference [95% CI]",
        "verdict",
    )
    seeds = _seed_means(paper) if paper is not None and len(paper.layouts) == 1 else None
    if seeds is not None:
        headers += ("proxy human, mean over training seeds: difference ± SE",)
    rows = []
    for cmp in chain:
        every = cmp.overall
        verdict = chain_verdict(every.normalized)
        row = (
            Cell(f"{cmp.b} < {cmp.a}"),
            Cell(str(every.returns.n), every.returns.n),
            _ci(every.normalized.diff, every.normalized.diff_ci, 3),
            _ci(every.returns.diff, every.returns.diff_ci, 1),
            Cell(verdict, verdict),
        )
        if seeds is not None:
            later, earlier = seeds.get(cmp.a), seeds.get(cmp.b)
            if later and earlier:
                diff, se = later.mean - earlier.mean, math.hypot(later.se, earlier.se)
                n = min(len(later.training_seeds), len(earlier.training_seeds))
                row += (Cell(f"{diff:.1f} ± {se:.1f} ({n} seed{'s' * (n > 1)})", diff),)
            else:
                row += (Cell("-"),)
        rows.append(row)
    first = chain[0]
    notes = (
        "Each row: the later minus the earlier agent of one step of the ordering, paired on the "
        f"(partner, layout, seat) cells both were evaluated on ({', '.join(first.layouts)}): the "
        "mean normalized score (cells of uninformative partners left out) and the mean return. "
        "CIs: percentile bootstrap "
        f"resampling cells with replacement ({first.provenance.reps} resamples, "
        f"random_state={first.provenance.random_state}). verdict, from the score difference: "
        "holds (its CI is above 0), reversed (below 0) or not resolved (the CI contains 0).",
    )
    if seeds is not None:
        notes += (
            "proxy human, mean over training seeds: the later minus the earlier reference "
            "entry's figure in the paper-style table (the mean over training seeds of each "
            "seed's mean return with the proxy human), ± the square root of the sum of their "
            "squared SEs across seeds (a seed's episode SE where only seed 0 is trained).",
        )
    notes += (provenance_text(first.provenance),)
    names = [chain[0].b] + [cmp.a for cmp in chain]
    return View(
        "compare",
        " < ".join(names) + ": does the ordering hold?",
        headers,
        (False, True, True, True, False) + (True,) * (seeds is not None),
        tuple(rows),
        notes,
    )
