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


def test_normalized_score_is_capped_at_one():
    assert stats.normalized_scores(np.array([150.0, 50.0]), np.array([100.0, 100.0])).tolist() == [
        1.0,
        0.5,
    ]


def test_normalized_score_without_positive_reference_is_nan():
    assert np.isnan(stats.normalized_scores(np.array([10.0]), np.array([0.0]))[0])


def _returns():
    rng = np.random.default_rng(3)
    return rng.integers(0, 10, size=(4, 2, 30)).astype(float) * 20


def test_group_mean_return_is_the_mean_over_its_tasks():
    x = _returns()
    boot = stats.bootstrap_cell_means(x, reps=100)
    g = stats.group_stats(x, np.full(4, 400.0), boot, {"first two": [0, 1]})["first two"]
    assert g.mean_return == pytest.approx(x[:2].mean())


def test_group_normalized_score_is_the_mean_of_task_scores():
    x = _returns()
    refs = np.array([100.0, 200.0, 300.0, 400.0])
    boot = stats.bootstrap_cell_means(x, reps=100)
    g = stats.group_stats(x, refs, boot, {"all": range(4)})["all"]
    expected = np.minimum(x.mean(axis=(1, 2)) / refs, 1).mean()
    assert g.normalized == pytest.approx(expected)


def test_group_ci_contains_its_point_estimate():
    x = _returns()
    boot = stats.bootstrap_cell_means(x, reps=500)
    g = stats.group_stats(x, np.full(4, 400.0), boot, {"all": range(4)})["all"]
    assert g.iqm_ci[0] <= g.iqm <= g.iqm_ci[1]


def test_group_skips_tasks_without_reference_in_normalized_scores():
    x = _returns()
    refs = np.array([np.nan, 0.0, 400.0, 400.0])
    boot = stats.bootstrap_cell_means(x, reps=50)
    g = stats.group_stats(x, refs, boot, {"all": range(4)})["all"]
    assert g.n_normalized == 2 and g.normalized == pytest.approx(x[2:].mean() / 400)


def test_episodes_for_ci_meets_the_half_width():
    n = stats.episodes_for_ci(sd=30, half_width=5)
    assert 1.96 * 30 / np.sqrt(2 * n) <= 5 < 1.96 * 30 / np.sqrt(2 * (n - 1))
