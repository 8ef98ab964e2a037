"""The ranking: every shown submission scored by the evaluator's statistics, with its provenance."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ahtbench import stats
from ahtbench.evaluate import BOOTSTRAP_REPS, STATS_SEED, game_seed
from ahtbench.kitchens.partner_set import NO_HUMAN_PROXY
from ahtbench.leaderboard.results import (
    FLOOR_ROLE,
    LAYOUTS_ORDER,
    REFERENCE,
    Results,
    StoredSubmission,
    TaskKey,
    _category_rank,
    layout_order,
    resolve_categories,
    resolve_layouts,
)

# Evaluation seeds are recorded as per-layout hashes (`evaluate.game_seed`); seeds below this
# are recognised and shown as the number the user passed.
SEED_SEARCH = 1000


# -- the ranking --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """One partner on one layout: a column of the cross-play matrix."""

    layout: str
    partner_id: str
    category: str
    reference_return: float  # R_ref; NaN without a reference result
    floor_return: float = math.nan  # R_floor; NaN without a floor result

    @property
    def informative(self) -> bool:
        """Whether normalized scores cover it: R_ref - R_floor of at least `stats.MIN_GAP`."""
        return bool(stats.informative(self.reference_return, self.floor_return))


@dataclass(frozen=True)
class Row:
    """One ranked submission.

    Attributes:
        rank: 1 = best; None for a submission that lacks some of the leaderboard's tasks (it is
            listed after the ranked ones, by its score on the tasks it has).
        overall: stats over all its tasks in the selection.
        categories, layouts: stats per partner category / layout (only groups it has).
        tasks: (layout, partner) -> (mean return, normalized score or NaN).
        episodes: its episodes in the selection.
        human: (games, mean return, CI low, CI high) of its games with people (95% bootstrap
            CI over games), or None where it has none.
    """

    rank: int | None
    submission: StoredSubmission
    overall: stats.GroupStats
    categories: dict[str, stats.GroupStats]
    layouts: dict[str, stats.GroupStats]
    tasks: dict[TaskKey, tuple[float, float]]
    episodes: int
    human: tuple[int, float, float, float] | None = None

    @property
    def name(self) -> str:
        return self.submission.name


@dataclass(frozen=True)
class Provenance:
    """Where the numbers come from (the leaderboard's footer).

    Attributes:
        episodes: episodes behind the shown rows.
        episodes_per_seat: distinct episode counts of the runs, e.g. (100,).
        seeds: evaluation seeds (the number passed to `ahtbench evaluate`), or the recorded run
            seed in hex where it is not one of the first SEED_SEARCH.
        date: day (UTC) of the newest finished run.
        normalizers: names of the normalizer submissions.
        ci: the bootstrap of the aggregates' CIs (`stats.CI_PARTNERS` or `stats.CI_EPISODES`).
        floor: name of the floor reference whose runs give R_floor ("" if none).
    """

    ahtbench_version: str
    partner_set_version: str
    episodes: int
    episodes_per_seat: tuple[int, ...]
    seeds: tuple[str, ...]
    date: str
    sources: tuple[str, ...]
    normalizers: tuple[str, ...]
    hidden: int
    reps: int = BOOTSTRAP_REPS
    random_state: int = STATS_SEED
    ci: str = stats.CI_PARTNERS
    floor: str = ""
    notes: tuple[str, ...] = ()
    """one line each, e.g. that a custom kitchen has no human-proxy partner"""


@dataclass(frozen=True)
class Leaderboard:
    """Ranked rows over a selection of layouts and partner categories."""

    layouts: tuple[str, ...]
    categories: tuple[str, ...]
    tasks: tuple[Task, ...]
    rows: tuple[Row, ...]
    provenance: Provenance

    @property
    def uninformative(self) -> tuple[Task, ...]:
        """The tasks left out of normalized scores (R_ref - R_floor under `stats.MIN_GAP`, or
        no reference or floor result)."""
        return tuple(t for t in self.tasks if not t.informative)

    def below_floor(self) -> tuple[tuple[str, str], ...]:
        """(reference entry, layout) where the entry's normalized score is not above every floor
        row's: the layouts on which it learned nothing a floor agent would not do."""
        floors = [r for r in self.rows if r.submission.role == FLOOR_ROLE]
        out = []
        for r in self.rows:
            if r.submission.role != REFERENCE or not floors:
                continue
            for lay, g in r.layouts.items():
                floor_best = [f.layouts[lay].normalized for f in floors if lay in f.layouts]
                floor_best = [x for x in floor_best if math.isfinite(x)]
                if floor_best and not g.normalized > max(floor_best):
                    out.append((r.name, lay))
        return tuple(out)


def leaderboard(
    results: Results,
    layouts: Sequence[str] | None = None,
    categories: Sequence[str] | None = None,
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
    ci: str = stats.CI_PARTNERS,
) -> Leaderboard:
    """Rank every shown submission (normalizers aside, floor rows included) by its overall
    normalized score.

    A submission is ranked when it has every task of the selection (every partner on the chosen
    layouts and categories that any submission has); rows are ordered by normalized score, then
    mean return, then name.

    Args:
        ci: `stats.CI_PARTNERS` (two-level bootstrap, the default) or `stats.CI_EPISODES`.
    """
    layouts = resolve_layouts(results, layouts)
    categories = resolve_categories(results, categories)
    refs = results.reference_returns()
    floors = results.floor_returns()
    all_tasks = sorted({t for s in results.ranked for t in s.tasks(layouts, categories)})
    kinds = {}
    for s in results.submissions:
        kinds |= s.categories
    tasks = tuple(
        Task(
            lay,
            pid,
            kinds[(lay, pid)],
            _known(refs.get((lay, pid))),
            _known(floors.get((lay, pid))),
        )
        for lay, pid in sorted(
            all_tasks, key=lambda t: (layout_order(t[0]), _category_rank(kinds[t]), t[1])
        )
    )
    rows = []
    for sub in results.ranked:
        mine = sub.tasks(layouts, categories)
        if not mine:
            continue
        complete = len(mine) == len(tasks)
        rows.append(_row(sub, mine, refs, floors, reps, random_state, ci, complete))
    rows.sort(key=_row_order)
    ranked, rank = [], 0
    for row in rows:
        if row.rank is not None:
            rank += 1
            row = _with_rank(row, rank)
        ranked.append(row)
    provenance = _provenance_of(results, layouts, categories, reps, random_state, ci)
    return Leaderboard(layouts, categories, tasks, tuple(ranked), provenance)


def _known(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _row(
    sub: StoredSubmission,
    tasks: list[TaskKey],
    refs: dict[TaskKey, float],
    floors: dict[TaskKey, float],
    reps: int,
    random_state: int,
    ci: str,
    complete: bool,
) -> Row:
    # Same cells, strata and draws as `evaluate.summarize`: tasks sorted by (layout, partner),
    # seat 0 then seat 1, strata (layout, category), one `stats.aggregate` call.
    cells = [[sub.cells[(*t, s)] for s in (0, 1)] for t in tasks]
    cell_means = np.array([[c.mean() for c in task] for task in cells])
    normalizers = np.array([refs.get(t, math.nan) for t in tasks])
    floor_means = np.array([floors.get(t, math.nan) for t in tasks])
    cats = [sub.categories[t] for t in tasks]
    groups: dict[str, list[int]] = {"all": list(range(len(tasks)))}
    for c in sorted(set(cats), key=_category_rank):
        groups[f"category:{c}"] = [i for i, x in enumerate(cats) if x == c]
    for lay in sorted({t[0] for t in tasks}, key=layout_order):
        groups[f"layout:{lay}"] = [i for i, t in enumerate(tasks) if t[0] == lay]
    strata = [(t[0], c) for t, c in zip(tasks, cats, strict=True)]
    agg = stats.aggregate(cells, normalizers, floor_means, strata, groups, ci, reps, random_state)
    task_means = cell_means.mean(axis=1)
    scores = stats.normalized_scores(task_means, normalizers, floor_means)
    return Row(
        rank=0 if complete else None,
        submission=sub,
        overall=agg["all"],
        categories={k[9:]: v for k, v in agg.items() if k.startswith("category:")},
        layouts={k[7:]: v for k, v in agg.items() if k.startswith("layout:")},
        tasks={t: (float(task_means[i]), float(scores[i])) for i, t in enumerate(tasks)},
        episodes=sum(len(c) for task in cells for c in task),
        human=_human(sub.human, reps, random_state),
    )


def _human(returns: np.ndarray, reps: int, random_state: int) -> tuple | None:
    if not len(returns):
        return None
    boot = stats.bootstrap_ragged_means([returns], reps, random_state)[:, 0]
    low, high = stats.percentile_ci(boot)
    return len(returns), float(returns.mean()), float(low), float(high)


def _row_order(row: Row) -> tuple:
    def desc(x: float) -> float:
        return -x if math.isfinite(x) else math.inf

    return (
        row.rank is None,
        desc(row.overall.normalized),
        desc(row.overall.mean_return),
        row.name,
    )


def _with_rank(row: Row, rank: int) -> Row:
    return replace(row, rank=rank)


def evaluation_seeds(run_seeds: Iterable[tuple[str, int]]) -> tuple[str, ...]:
    """The evaluation seeds behind recorded (layout, run seed) pairs, as text, sorted."""
    run_seeds = set(run_seeds)
    table = {
        (layout, game_seed(s, layout)): s
        for layout in {lay for lay, _ in run_seeds}
        for s in range(SEED_SEARCH)
    }
    known = sorted({table[k] for k in run_seeds if k in table})
    unknown = sorted({f"{seed:#x}" for k in run_seeds if k not in table for seed in [k[1]]})
    return tuple(str(s) for s in known) + tuple(unknown)


def _provenance_of(
    results: Results,
    layouts: Sequence[str],
    categories: Sequence[str],
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
    ci: str = stats.CI_PARTNERS,
) -> Provenance:
    """Provenance of the ranked submissions' results on `layouts` x `categories`."""
    subs = results.ranked
    cells = [
        v
        for s in subs
        for c, v in s.cells.items()
        if c[0] in layouts and s.categories[c[:2]] in categories
    ]
    return Provenance(
        ahtbench_version=results.ahtbench_version,
        partner_set_version=results.partner_set_version,
        episodes=sum(len(v) for v in cells),
        episodes_per_seat=tuple(sorted({len(v) for v in cells})),
        seeds=evaluation_seeds({k for s in subs for k in s.run_seeds if k[0] in layouts}),
        date=max((s.finished for s in subs), default="")[:10],
        sources=results.sources,
        normalizers=tuple(s.name for s in results.normalizers),
        hidden=results.hidden,
        reps=reps,
        random_state=random_state,
        ci=ci,
        floor=results.floor.name if results.floor else "",
        notes=tuple(
            NO_HUMAN_PROXY.format(kitchen=lay) for lay in layouts if lay not in LAYOUTS_ORDER
        ),
    )
