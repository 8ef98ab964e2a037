"""Statistics of cross-play results: pure functions over arrays, rliable-style, seeded explicitly.

Shapes used throughout:

* ``returns``: (T, S, N) float, the episode returns of T tasks (a task is one partner on one
  layout), S seats (2) and N episodes per (task, seat) cell; ``cells``: the same as T sequences
  of S arrays, for cells of different sizes;
* ``references``, ``floors``: (T,) float, `R_ref` and `R_floor` of each task (see
  `normalized_scores`).

Two bootstraps give the confidence intervals of aggregates (percentile intervals over ``reps``
resamples; one resample draw serves all groups of an evaluation, so their intervals are
consistent):

* ``partners`` (the default, `two_level_bootstrap`): each resample draws the partners of every
  stratum (a layout and partner category) with replacement, then the episodes of every drawn
  (partner, seat) cell with replacement. Its interval says how much a score depends on *which*
  partners were met, not only on episode noise. rliable's `StratifiedBootstrap` with
  ``task_bootstrap=True`` is the same procedure with one stratum (tests compare the two).
* ``episodes`` (`episode_bootstrap`): every cell's episodes are resampled, the partners stay
  (rliable's default, ``task_bootstrap=False``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_REPS = 2000
IQM_CUT = 0.25
# A partner with which the best reference gains less than one soup (20 points) over what the
# partner achieves alone cannot tell agents apart: it is left out of normalized scores.
MIN_GAP = 20.0
CI_PARTNERS = "partners"
CI_EPISODES = "episodes"
CI_METHODS = (CI_PARTNERS, CI_EPISODES)
SCORE_DEFINITION = (
    "normalized score per partner = (R - R_floor) / (R_ref - R_floor), not clipped: R = mean "
    "return with the partner (both seats), R_floor = the partner with the always-stay agent "
    "(reference:floor), R_ref = best mean return of any other reference (the scripted chef, "
    f"--reference entries); partners with R_ref - R_floor < {MIN_GAP:g} are left out"
)


def mean_and_se(x: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error (sample std with ddof=1 over sqrt(n)) along `axis`.

    Args:
        x: (..., N) values; N >= 1 (the SE of a single value is 0).

    Returns:
        (mean, se), each of x's shape without `axis`.
    """
    x = np.asarray(x, np.float64)
    n = x.shape[axis]
    se = x.std(axis=axis, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(np.delete(x.shape, axis))
    return x.mean(axis=axis), se


def bootstrap_cell_means(
    returns: np.ndarray, reps: int = DEFAULT_REPS, random_state: int | np.random.Generator = 0
) -> np.ndarray:
    """Means of `reps` stratified bootstrap resamples of every cell.

    Args:
        returns: (..., N) episode returns; each leading index is one cell (e.g. (T, S, N)).
        reps: number of resamples.
        random_state: seed or Generator; the same seed gives the same resamples.

    Returns:
        (reps, ...) float64: the mean of each cell in each resample.
    """
    x = np.asarray(returns, np.float64)
    out = bootstrap_ragged_means(list(x.reshape(-1, x.shape[-1])), reps, random_state)
    return out.reshape(reps, *x.shape[:-1])


def bootstrap_ragged_means(
    cells: Sequence[np.ndarray],
    reps: int = DEFAULT_REPS,
    random_state: int | np.random.Generator = 0,
) -> np.ndarray:
    """`bootstrap_cell_means` for cells of different sizes (the same draws where sizes agree).

    Args:
        cells: C arrays of shape (N_c,), N_c >= 1: the episode returns of each cell.
        reps: number of resamples.
        random_state: seed or Generator.

    Returns:
        (reps, C) float64: the mean of each cell in each resample.
    """
    rng = np.random.default_rng(random_state)
    out = np.empty((reps, len(cells)))
    for c, values in enumerate(cells):
        values = np.asarray(values, np.float64)
        n = len(values)
        out[:, c] = values[rng.integers(0, n, size=(reps, n))].mean(axis=1)
    return out


def percentile_ci(samples: np.ndarray, alpha: float = 0.05) -> np.ndarray:
    """Percentile interval of bootstrap samples.

    Args:
        samples: (reps, ...) statistic per resample.
        alpha: 1 - confidence level.

    Returns:
        (..., 2) float64 lower and upper bounds (NaN where every sample is NaN).
    """
    samples = np.asarray(samples, np.float64)
    lo_hi = (
        np.nanquantile(samples, [alpha / 2, 1 - alpha / 2], axis=0)
        if np.isfinite(samples).any()
        else np.full((2, *samples.shape[1:]), np.nan)
    )
    return np.moveaxis(lo_hi, 0, -1)


def interquartile_mean(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mean of the middle 50%: sort, drop floor(n / 4) values at each end (scipy's trim_mean
    with proportion 0.25, as rliable's IQM), average the rest. NaNs are left out (n counts the
    finite values); with no finite value the result is NaN.

    Args:
        x: (..., T) values.

    Returns:
        x's shape without `axis`.
    """
    x = np.moveaxis(np.asarray(x, np.float64), axis, -1)
    x = np.sort(x, axis=-1)  # NaNs last
    n = np.isfinite(x).sum(axis=-1)
    cut = (IQM_CUT * n).astype(np.int64)
    pos = np.arange(x.shape[-1])
    keep = (pos >= cut[..., None]) & (pos < (n - cut)[..., None])
    total = np.where(keep, x, 0.0).sum(axis=-1)
    count = keep.sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def informative(references: np.ndarray, floors: np.ndarray, min_gap: float = MIN_GAP) -> np.ndarray:
    """Whether a task can tell agents apart: `R_ref - R_floor >= min_gap` (both known).

    Args:
        references, floors: (..., T) `R_ref` and `R_floor`.

    Returns:
        (..., T) bool.
    """
    gap = np.asarray(references, np.float64) - np.asarray(floors, np.float64)
    return np.isfinite(gap) & (gap >= min_gap)


def normalized_scores(
    task_means: np.ndarray,
    references: np.ndarray,
    floors: np.ndarray,
    min_gap: float = MIN_GAP,
) -> np.ndarray:
    """Normalized score of each task: ``(R - R_floor) / (R_ref - R_floor)``, not clipped.

    `R` is the agent's mean return with the partner, `R_floor` the partner's return with the
    always-stay agent (what it achieves alone), `R_ref` the best mean return of any other
    reference with it (both seats pooled). 0 is doing nothing, 1 is the best reference; below 0
    the agent gets in its partner's way, above 1 it beats every reference. A task that is not
    `informative` has no score (NaN).

    Args:
        task_means: (..., T) mean return per task.
        references, floors: (..., T) `R_ref` and `R_floor` per task (broadcast against
            task_means).

    Returns:
        (..., T) float64 (NaN where not informative).
    """
    ref = np.asarray(references, np.float64)
    floor = np.asarray(floors, np.float64)
    valid = informative(ref, floor, min_gap)
    with np.errstate(divide="ignore", invalid="ignore"):
        scores = (np.asarray(task_means, np.float64) - floor) / (ref - floor)
    return np.where(valid, scores, np.nan)


@dataclass(frozen=True)
class CellStats:
    """Per (task, seat) cell statistics; every field is (T, S) (`ci` is (T, S, 2))."""

    mean: np.ndarray
    se: np.ndarray
    ci: np.ndarray


@dataclass(frozen=True)
class GroupStats:
    """Aggregate over a group of tasks (a category, a layout, or all).

    Attributes:
        n_tasks: tasks in the group.
        n_normalized: informative tasks (those the normalized scores cover).
        mean_return, mean_return_ci: mean over tasks of the task's mean return (both seats).
        normalized, normalized_ci: mean over informative tasks of the normalized score.
        iqm, iqm_ci: interquartile mean over informative tasks of the normalized score.
    """

    n_tasks: int
    n_normalized: int
    mean_return: float
    mean_return_ci: tuple[float, float]
    normalized: float
    normalized_ci: tuple[float, float]
    iqm: float
    iqm_ci: tuple[float, float]


def cell_stats(returns: np.ndarray, boot_means: np.ndarray, alpha: float = 0.05) -> CellStats:
    """Mean, SE and bootstrap CI of every cell.

    Args:
        returns: (T, S, N) episode returns.
        boot_means: (reps, T, S) from `bootstrap_cell_means(returns)`.
    """
    mean, se = mean_and_se(returns)
    return CellStats(mean=mean, se=se, ci=percentile_ci(boot_means, alpha))


@dataclass(frozen=True)
class Bootstrap:
    """Resamples of the (task, seat) cells of an evaluation.

    Attributes:
        draws: (reps, T) int64: the task drawn into each of the T slots of each resample (the
            identity for `episode_bootstrap`).
        means: (reps, T, S) float64: the mean of the resampled episodes of each slot and seat.
    """

    draws: np.ndarray
    means: np.ndarray


def episode_bootstrap(
    cells: Sequence[Sequence[np.ndarray]],
    reps: int = DEFAULT_REPS,
    random_state: int | np.random.Generator = 0,
) -> Bootstrap:
    """Episodes resampled within each (task, seat) cell; the tasks stay.

    Args:
        cells: T sequences of S arrays (N_ts,): the episode returns of each cell.

    Returns:
        the `Bootstrap` (the same draws as `bootstrap_ragged_means` of the flattened cells).
    """
    n_tasks, n_seats = len(cells), len(cells[0])
    flat = [c for task in cells for c in task]
    means = bootstrap_ragged_means(flat, reps, random_state).reshape(reps, n_tasks, n_seats)
    return Bootstrap(np.broadcast_to(np.arange(n_tasks), (reps, n_tasks)), means)


def two_level_bootstrap(
    cells: Sequence[Sequence[np.ndarray]],
    strata: Sequence,
    reps: int = DEFAULT_REPS,
    random_state: int | np.random.Generator = 0,
) -> Bootstrap:
    """Partners resampled within strata, then episodes within every drawn (partner, seat) cell.

    Each resample fills the slots of every stratum with tasks of that stratum drawn with
    replacement, then resamples each slot's episodes with replacement, independently for every
    slot (a task drawn twice gets two episode resamples), as rliable's `StratifiedBootstrap`
    with ``task_bootstrap=True`` does within its one stratum.

    Args:
        cells: T sequences of S arrays (N_ts,): the episode returns of each cell.
        strata: (T,) hashable label of each task's stratum.
        reps: number of resamples.
        random_state: seed or Generator.

    Returns:
        the `Bootstrap`.
    """
    rng = np.random.default_rng(random_state)
    labels = list(strata)
    n_tasks, n_seats = len(cells), len(cells[0])
    if len(labels) != n_tasks:
        raise ValueError(f"{len(labels)} strata labels for {n_tasks} tasks")
    draws = np.empty((reps, n_tasks), np.int64)
    for label in dict.fromkeys(labels):
        members = np.array([t for t, x in enumerate(labels) if x == label])
        draws[:, members] = members[rng.integers(0, len(members), size=(reps, len(members)))]
    means = np.empty((reps, n_tasks, n_seats))
    for task in range(n_tasks):
        hit = draws == task
        count = int(hit.sum())
        if not count:
            continue
        for seat in range(n_seats):
            values = np.asarray(cells[task][seat], np.float64)
            n = len(values)
            means[:, :, seat][hit] = values[rng.integers(0, n, size=(count, n))].mean(axis=1)
    return Bootstrap(draws, means)


def _group_statistics(
    cell_means: np.ndarray, references: np.ndarray, floors: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(..., T, S) cell means, (..., T) R_ref and R_floor -> (...,) mean return, normalized
    mean and IQM over the informative tasks (NaN if there is none)."""
    task_means = cell_means.mean(axis=-1)
    scores = normalized_scores(task_means, references, floors)
    valid = np.isfinite(scores)
    count = valid.sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        normalized = np.where(valid, scores, 0.0).sum(axis=-1) / count
    normalized = np.where(count > 0, normalized, np.nan)
    return task_means.mean(axis=-1), normalized, interquartile_mean(scores)


def group_stats(
    cell_means: np.ndarray,
    references: np.ndarray,
    floors: np.ndarray,
    boot: Bootstrap,
    groups: Mapping[str, Sequence[int]],
    alpha: float = 0.05,
) -> dict[str, GroupStats]:
    """Aggregates with bootstrap CIs for named groups of tasks.

    Args:
        cell_means: (T, S) mean return of every (task, seat) cell.
        references, floors: (T,) `R_ref` and `R_floor` (see `normalized_scores`).
        boot: resamples of the same cells; with `two_level_bootstrap`, every group must be a
            union of strata.
        groups: name -> indices of the tasks in that group (e.g. {"all": range(T)}).
        alpha: 1 - confidence level.

    Returns:
        name -> GroupStats, in the order of `groups`.
    """
    cell_means = np.asarray(cell_means, np.float64)
    references = np.asarray(references, np.float64)
    floors = np.asarray(floors, np.float64)
    valid = informative(references, floors)
    out = {}
    for name, idx in groups.items():
        idx = np.asarray(list(idx), np.int64)
        point = _group_statistics(cell_means[idx], references[idx], floors[idx])
        drawn = boot.draws[:, idx]
        resampled = _group_statistics(boot.means[:, idx], references[drawn], floors[drawn])
        cis = [tuple(float(v) for v in percentile_ci(b, alpha)) for b in resampled]
        out[name] = GroupStats(
            n_tasks=len(idx),
            n_normalized=int(valid[idx].sum()),
            mean_return=float(point[0]),
            mean_return_ci=cis[0],
            normalized=float(point[1]),
            normalized_ci=cis[1],
            iqm=float(point[2]),
            iqm_ci=cis[2],
        )
    return out


def aggregate(
    cells: Sequence[Sequence[np.ndarray]],
    references: np.ndarray,
    floors: np.ndarray,
    strata: Sequence,
    groups: Mapping[str, Sequence[int]],
    ci: str = CI_PARTNERS,
    reps: int = DEFAULT_REPS,
    random_state: int = 0,
    alpha: float = 0.05,
) -> dict[str, GroupStats]:
    """`group_stats` of an evaluation's cells with the chosen bootstrap (the evaluator's and the
    leaderboard's one computation).

    Args:
        cells: T sequences of S arrays: the episode returns of each (task, seat) cell.
        references, floors: (T,) `R_ref` and `R_floor`.
        strata: (T,) stratum of each task (its layout and partner category); informative and
            uninformative tasks are resampled apart, so every resample scores as many tasks.
        groups: name -> task indices; each a union of strata.
        ci: `CI_PARTNERS` (two-level bootstrap) or `CI_EPISODES` (episodes only).
    """
    if ci not in CI_METHODS:
        raise ValueError(f"ci must be one of {CI_METHODS}, got {ci!r}")
    cell_means = np.array([[np.mean(c) for c in task] for task in cells], np.float64)
    if ci == CI_EPISODES:
        boot = episode_bootstrap(cells, reps, random_state)
    else:
        valid = informative(references, floors)
        boot = two_level_bootstrap(
            cells, [(x, bool(v)) for x, v in zip(strata, valid, strict=True)], reps, random_state
        )
    return group_stats(cell_means, references, floors, boot, groups, alpha)


@dataclass(frozen=True)
class PairedDifference:
    """Mean of a - b over paired tasks, with a bootstrap CI that resamples whole tasks.

    Attributes:
        n: tasks with a value for both (NaN pairs are left out).
        mean_a, mean_b: means over those tasks.
        diff: mean_a - mean_b.
        diff_ci: percentile interval of diff over the resamples.
    """

    n: int
    mean_a: float
    mean_b: float
    diff: float
    diff_ci: tuple[float, float]


def paired_difference(
    a: np.ndarray,
    b: np.ndarray,
    reps: int = DEFAULT_REPS,
    random_state: int | np.random.Generator = 0,
    alpha: float = 0.05,
) -> PairedDifference:
    """Difference of two agents' means over the same tasks, paired: every resample draws T tasks
    with replacement and uses both agents' values of the drawn tasks.

    Args:
        a, b: (T,) per-task values (e.g. mean returns) of two agents on the same T tasks.

    Returns:
        the `PairedDifference` (all NaN with n = 0 when no task has both values).
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"a and b must have the same (T,) shape; got {a.shape} and {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    n = len(a)
    if n == 0:
        return PairedDifference(0, np.nan, np.nan, np.nan, (np.nan, np.nan))
    rng = np.random.default_rng(random_state)
    idx = rng.integers(0, n, size=(reps, n))
    boot = (a - b)[idx].mean(axis=1)
    lo, hi = percentile_ci(boot, alpha)
    return PairedDifference(
        n=n,
        mean_a=float(a.mean()),
        mean_b=float(b.mean()),
        diff=float(a.mean() - b.mean()),
        diff_ci=(float(lo), float(hi)),
    )


def episodes_for_ci(sd: float, half_width: float, seats: int = 2, z: float = 1.96) -> int:
    """Episodes per seat so that a task's mean (over `seats` seats) has a 95% CI half-width of
    at most `half_width` when episode returns have standard deviation `sd`."""
    return int(np.ceil((z * sd / half_width) ** 2 / seats))
