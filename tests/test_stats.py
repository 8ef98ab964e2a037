"""Statistics: means, bootstrap intervals, IQM and normalized scores, on known answers."""

import numpy as np
import pytest

from ahtbench import stats


def test_standard_error_is_sample_std_over_sqrt_n():
    x = np.array([[0.0, 20.0, 40.0, 60.0]])
    mean, se = stats.mean_and_se(x)
    assert mean[0] == 30.0 and se[0] == pytest.approx(np.std(x, ddof=1) / 2)


def test_standard_error_of_a_single_episode_is_zero():
    assert stats.mean_and_se(np.array([[7.0]]))[1][0] == 0.0


def test_bootstrap_with_the_same_random_state_repeats_exactly():
    x = np.random.default_rng(1).normal(size=(3, 2, 20))
    a = stats.bootstrap_cell_means(x, reps=50, random_state=7)
    b = stats.bootstrap_cell_means(x, reps=50, random_state=7)
    assert np.array_equal(a, b)


def test_bootstrap_with_another_random_state_differs():
    x = np.random.default_rng(1).normal(size=(3, 2, 20))
    a = stats.bootstrap_cell_means(x, reps=50, random_state=7)
    b = stats.bootstrap_cell_means(x, reps=50, random_state=8)
    assert not np.array_equal(a, b)


def test_bootstrap_means_have_shape_reps_by_cells():
    x = np.zeros((4, 2, 10))
    assert stats.bootstrap_cell_means(x, reps=30).shape == (30, 4, 2)


def test_bootstrap_resamples_within_each_cell_only():
    # Cells of constant, distinct values: any resample of a cell keeps that cell's value.
    x = np.arange(6, dtype=float).reshape(3, 2, 1) * np.ones((1, 1, 5))
    boot = stats.bootstrap_cell_means(x, reps=20)
    assert np.array_equal(boot, np.broadcast_to(x[..., 0], boot.shape))


def test_percentile_ci_of_constant_samples_is_a_point():
    assert np.array_equal(stats.percentile_ci(np.full((100, 2), 3.0)), [[3.0, 3.0], [3.0, 3.0]])


def test_percentile_ci_of_known_normal_mean_has_the_textbook_width():
    x = np.random.default_rng(0).normal(100.0, 20.0, size=(1, 400))
    lo, hi = stats.percentile_ci(stats.bootstrap_cell_means(x, reps=4000, random_state=0))[0]
    assert (hi - lo) / 2 == pytest.approx(1.96 * 20 / np.sqrt(400), rel=0.1)


def test_interquartile_mean_drops_a_quarter_at_each_end():
    assert stats.interquartile_mean(np.array([100.0, 1, 2, 3, 4, 5, 6, -100])) == 3.5


def test_interquartile_mean_of_three_values_is_their_mean():
    assert stats.interquartile_mean(np.array([0.0, 3.0, 9.0])) == 4.0


def test_normalized_score_by_hand():
    # R = 70 with a partner that makes 40 alone and 100 with the best reference: (70-40)/(100-40).
    scores = stats.normalized_scores(np.array([70.0]), np.array([100.0]), np.array([40.0]))
    assert scores[0] == pytest.approx(0.5)


def test_normalized_score_is_not_clipped():
    scores = stats.normalized_scores(
        np.array([130.0, 20.0]), np.array([100.0, 100.0]), np.array([40.0, 40.0])
    )
    assert scores.tolist() == pytest.approx([1.5, -1 / 3])


def test_doing_what_the_partner_does_alone_scores_zero():
    assert stats.normalized_scores(np.array([40.0]), np.array([100.0]), np.array([40.0]))[0] == 0


def test_partner_with_less_than_one_soup_between_floor_and_reference_has_no_score():
    scores = stats.normalized_scores(
        np.array([50.0, 50.0, 50.0]), np.array([59.0, 60.0, np.nan]), np.array([40.0, 40.0, 0.0])
    )
    assert np.isnan(scores[0]) and scores[1] == pytest.approx(0.5) and np.isnan(scores[2])


def _returns():
    rng = np.random.default_rng(3)
    return rng.integers(0, 10, size=(4, 2, 30)).astype(float) * 20


def _cells(x):
    return [list(task) for task in x]


def test_group_mean_return_is_the_mean_over_its_tasks():
    x = _returns()
    g = stats.aggregate(
        _cells(x), np.full(4, 400.0), np.zeros(4), "aabb", {"first two": [0, 1]}, reps=100
    )["first two"]
    assert g.mean_return == pytest.approx(x[:2].mean())


def test_group_normalized_score_is_the_mean_of_task_scores():
    x = _returns()
    refs = np.array([100.0, 200.0, 300.0, 400.0])
    floors = np.array([0.0, 20.0, 40.0, 60.0])
    g = stats.aggregate(_cells(x), refs, floors, "aaaa", {"all": range(4)}, reps=100)["all"]
    expected = ((x.mean(axis=(1, 2)) - floors) / (refs - floors)).mean()
    assert g.normalized == pytest.approx(expected)


@pytest.mark.parametrize("ci", stats.CI_METHODS)
def test_group_ci_contains_its_point_estimate(ci):
    x = _returns()
    g = stats.aggregate(
        _cells(x), np.full(4, 400.0), np.zeros(4), "aabb", {"all": range(4)}, ci, reps=500
    )["all"]
    assert g.iqm_ci[0] <= g.iqm <= g.iqm_ci[1]
    assert g.normalized_ci[0] <= g.normalized <= g.normalized_ci[1]


def test_uninformative_tasks_are_left_out_of_normalized_scores_and_counted():
    x = _returns()
    refs = np.array([np.nan, 30.0, 400.0, 400.0])
    floors = np.array([0.0, 20.0, 0.0, 0.0])  # task 1: 10 points between floor and reference
    g = stats.aggregate(_cells(x), refs, floors, "aaaa", {"all": range(4)}, reps=50)["all"]
    assert g.n_tasks == 4 and g.n_normalized == 2
    assert g.normalized == pytest.approx(x[2:].mean() / 400)
    assert g.mean_return == pytest.approx(x.mean())


def test_two_level_bootstrap_draws_partners_only_within_their_stratum():
    x = np.arange(6, dtype=float)[:, None, None] * np.ones((6, 2, 5))
    boot = stats.two_level_bootstrap(_cells(x), "aaabbb", reps=200, random_state=0)
    assert set(np.unique(boot.draws[:, :3])) == {0, 1, 2}
    assert set(np.unique(boot.draws[:, 3:])) == {3, 4, 5}
    # constant cells: a slot's resampled mean is the value of the task drawn into it
    assert np.array_equal(boot.means[..., 0], boot.draws.astype(float))


def test_two_level_bootstrap_repeats_with_the_same_random_state():
    x = _returns()
    a = stats.two_level_bootstrap(_cells(x), "aabb", reps=50, random_state=4)
    b = stats.two_level_bootstrap(_cells(x), "aabb", reps=50, random_state=4)
    assert np.array_equal(a.draws, b.draws) and np.array_equal(a.means, b.means)


def test_partner_ci_is_wider_than_the_episode_ci_when_partners_differ():
    # Eight partners of one stratum with very different returns and little episode noise.
    rng = np.random.default_rng(0)
    levels = np.linspace(40.0, 320.0, 8)
    x = levels[:, None, None] + rng.normal(0, 5, size=(8, 2, 50))
    refs, floors = np.full(8, 400.0), np.zeros(8)
    width = {}
    for ci in stats.CI_METHODS:
        g = stats.aggregate(_cells(x), refs, floors, "a" * 8, {"all": range(8)}, ci, 1000)["all"]
        width[ci] = g.normalized_ci[1] - g.normalized_ci[0]
    assert width[stats.CI_PARTNERS] > 5 * width[stats.CI_EPISODES]


def test_partner_ci_equals_the_episode_ci_with_one_partner_per_stratum():
    # Nothing to resample at the partner level: both bootstraps draw the same partners.
    x = _returns()
    refs, floors = np.full(4, 400.0), np.zeros(4)
    both = [
        stats.aggregate(_cells(x), refs, floors, "abcd", {"all": range(4)}, ci, 4000)["all"]
        for ci in stats.CI_METHODS
    ]
    lo_hi = [g.normalized_ci for g in both]
    assert lo_hi[0] == pytest.approx(lo_hi[1], abs=0.01)


def test_interquartile_mean_leaves_out_nans():
    assert stats.interquartile_mean(np.array([100.0, 1, 2, 3, np.nan, 4, 5, 6, -100])) == 3.5


def test_episodes_for_ci_meets_the_half_width():
    n = stats.episodes_for_ci(sd=30, half_width=5)
    assert 1.96 * 30 / np.sqrt(2 * n) <= 5 < 1.96 * 30 / np.sqrt(2 * (n - 1))


# -- agreement with rliable ------------------------------------------------------------------


@pytest.fixture(scope="module")
def rliable():
    """rliable's library and metrics modules (the `dev` extra).

    arch < 8 (which rliable pins) decorates one of its own plotting methods with pandas'
    private ``deprecate_kwarg`` in its pandas-2 form, which pandas 3 rejects at import; the
    decorator is given its old form while arch is imported, then restored. Nothing rliable's
    bootstrap or metrics use is touched.
    """
    import pandas.util._decorators as decorators

    original = decorators.deprecate_kwarg

    def pandas2_form(*args, **kwargs):
        if args and isinstance(args[0], str):
            args = (FutureWarning, *args)
        return original(*args, **kwargs)

    decorators.deprecate_kwarg = pandas2_form
    try:
        from rliable import library, metrics
    finally:
        decorators.deprecate_kwarg = original
    return library, metrics


def test_interquartile_mean_equals_rliables_iqm(rliable):
    _, metrics = rliable
    scores = np.random.default_rng(5).normal(0.5, 0.3, size=(7, 13))  # (runs, tasks)
    assert stats.interquartile_mean(scores.ravel()) == pytest.approx(metrics.aggregate_iqm(scores))


def _score_matrix():
    """(runs, tasks) scores of 12 partners that differ a lot, 30 episodes each."""
    rng = np.random.default_rng(11)
    return rng.normal(np.linspace(0.0, 1.0, 12), 0.4, size=(30, 12))


@pytest.mark.parametrize(
    ("ci", "task_bootstrap"), [(stats.CI_PARTNERS, True), (stats.CI_EPISODES, False)]
)
def test_bootstrap_intervals_agree_with_rliables_stratified_bootstrap(rliable, ci, task_bootstrap):
    library, _ = rliable
    scores = _score_matrix()
    n_tasks = scores.shape[1]
    # One seat; returns of 100 x the score with R_floor = 0 and R_ref = 100 score the scores.
    cells = [[100 * scores[:, t]] for t in range(n_tasks)]
    refs, floors = np.full(n_tasks, 100.0), np.zeros(n_tasks)
    strata, everything = ["one"] * n_tasks, {"all": range(n_tasks)}
    ours = stats.aggregate(cells, refs, floors, strata, everything, ci, 4000, 0)["all"]

    def mean_and_iqm(x):  # the statistics of (runs, tasks): over tasks of each task's mean
        task_means = x.mean(axis=0)
        return np.array([task_means.mean(), stats.interquartile_mean(task_means)])

    points, intervals = library.get_interval_estimates(
        {"agent": scores}, mean_and_iqm, reps=4000, task_bootstrap=task_bootstrap
    )
    assert [ours.normalized, ours.iqm] == pytest.approx(points["agent"])
    (lo_mean, lo_iqm), (hi_mean, hi_iqm) = intervals["agent"]
    width = hi_mean - lo_mean
    assert ours.normalized_ci == pytest.approx((lo_mean, hi_mean), abs=0.06 * width)
    assert ours.iqm_ci == pytest.approx((lo_iqm, hi_iqm), abs=0.06 * (hi_iqm - lo_iqm))
