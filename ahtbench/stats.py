"""Statistics of cross-play results: pure functions over arrays, rliable-style, seeded explicitly.

Shapes used throughout:

* ``returns``: (T, S, N) float, the episode returns of T tasks (a task is one partner on one
  layout), S seats (2) and N episodes per (task, seat) cell;
* ``normalizers``: (T,) float, the reference return of each task (see `normalized_scores`).

Confidence intervals are percentile intervals of a stratified bootstrap: every (task, seat) cell's
episodes are resampled with replacement independently of the other cells (rliable resamples runs
within each task in the same way), and every statistic is recomputed on each of ``reps`` resamples.
One resample draw serves all groups of an evaluation, so their intervals are consistent.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_REPS = 2000
IQM_CUT = 0.25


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
    with proportion 0.25, as rliable's IQM), average the rest.

    Args:
        x: (..., T) values.

    Returns:
        x's shape without `axis`.
    """
    x = np.sort(np.asarray(x, np.float64), axis=axis)
    n = x.shape[axis]
    cut = int(IQM_CUT * n)
    return np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def normalized_scores(task_means: np.ndarray, normalizers: np.ndarray) -> np.ndarray:
    """Normalized score of each task: mean return over the reference return, capped at 1.

    The reference return of a task (partner on layout) is the best mean return that any reference
    agent reached with that partner on that layout, both seats pooled (BR-Prox-like). A task whose
    reference return is not positive has no normalized score (NaN).

    Args:
        task_means: (..., T) mean return per task.
        normalizers: (T,) reference return per task.

    Returns:
        (..., T) float64 in [0, 1] (or NaN).
    """
    ref = np.asarray(normalizers, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        scores = np.minimum(np.asarray(task_means, np.float64) / ref, 1.0)
    return np.where(ref > 0, scores, np.nan)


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
        n_normalized: tasks with a reference return (those the normalized scores cover).
        mean_return, mean_return_ci: mean over tasks of the task's mean return (both seats).
        normalized, normalized_ci: mean over tasks of the normalized score.
        iqm, iqm_ci: interquartile mean over tasks of the normalized score.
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


def _group_statistics(
    cell_means: np.ndarray, normalizers: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(..., T, S) cell means -> (...,) mean return, normalized mean, IQM (NaN if none valid)."""
    task_means = cell_means.mean(axis=-1)
    mean_return = task_means.mean(axis=-1)
    valid = np.asarray(normalizers) > 0
    if not valid.any():
        nan = np.full(mean_return.shape, np.nan)
        return mean_return, nan, nan
    scores = normalized_scores(task_means[..., valid], np.asarray(normalizers)[valid])
    return mean_return, scores.mean(axis=-1), interquartile_mean(scores)


def group_stats(
    returns: np.ndarray,
    normalizers: np.ndarray,
    boot_means: np.ndarray,
    groups: Mapping[str, Sequence[int]],
    alpha: float = 0.05,
) -> dict[str, GroupStats]:
    """Aggregates with stratified-bootstrap CIs for named groups of tasks.

    Args:
        returns: (T, S, N) episode returns.
        normalizers: (T,) reference returns (see `normalized_scores`).
        boot_means: (reps, T, S) from `bootstrap_cell_means(returns)`.
        groups: name -> indices of the tasks in that group (e.g. {"all": range(T)}).
        alpha: 1 - confidence level.

    Returns:
        name -> GroupStats, in the order of `groups`.
    """
    cell_means = np.asarray(returns, np.float64).mean(axis=-1)
    return group_stats_of_means(cell_means, normalizers, boot_means, groups, alpha)


def group_stats_of_means(
    cell_means: np.ndarray,
    normalizers: np.ndarray,
    boot_means: np.ndarray,
    groups: Mapping[str, Sequence[int]],
    alpha: float = 0.05,
) -> dict[str, GroupStats]:
    """`group_stats` from the cell means, for cells of different sizes.

    Args:
        cell_means: (T, S) mean return of every (task, seat) cell.
        normalizers: (T,) reference returns.
        boot_means: (reps, T, S) bootstrap means of the same cells (`bootstrap_ragged_means`
            reshaped).
        groups: name -> indices of the tasks in that group.
        alpha: 1 - confidence level.
    """
    cell_means = np.asarray(cell_means, np.float64)
    normalizers = np.asarray(normalizers, np.float64)
    out = {}
    for name, idx in groups.items():
        idx = np.asarray(list(idx), np.int64)
        point = _group_statistics(cell_means[idx], normalizers[idx])
        boot = _group_statistics(boot_means[:, idx], normalizers[idx])
        cis = [tuple(float(v) for v in percentile_ci(b, alpha)) for b in boot]
        out[name] = GroupStats(
            n_tasks=len(idx),
            n_normalized=int((normalizers[idx] > 0).sum()),
            mean_return=float(point[0]),
            mean_return_ci=cis[0],
            normalized=float(point[1]),
            normalized_ci=cis[1],
            iqm=float(point[2]),
            iqm_ci=cis[2],
        )
    return out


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
