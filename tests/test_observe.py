import numpy as np
import pytest

from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.overcooked.observe import observe
from ahtbench.overcooked.spaces import observation_space


@pytest.mark.parametrize("name", LAYOUTS)
def test_observation_matches_declared_space(name):
    layout = LAYOUTS[name]
    obs = observe(engine.reset(layout, 3, 0))
    space = observation_space(layout)
    assert obs.shape == (2, 3, *space.shape) and obs.dtype == space.dtype
    assert all(space.contains(obs[seat, g]) for seat in (0, 1) for g in range(3))


@pytest.mark.parametrize("name", LAYOUTS)
def test_each_seat_sees_its_own_position_in_channel_zero(name):
    layout = LAYOUTS[name]
    s = engine.reset(layout, 2, 0)
    obs = observe(s)
    for seat in (0, 1):
        own = obs[seat, :, :, :, 0].reshape(2, -1).argmax(axis=1)
        other = obs[seat, :, :, :, 1].reshape(2, -1).argmax(axis=1)
        assert (own == s.pos[:, seat]).all() and (other == s.pos[:, 1 - seat]).all()


def test_urgency_layer_turns_on_with_fewer_than_40_steps_left():
    layout = LAYOUTS["cramped_room"]
    s = engine.reset(layout, 1, 0)
    flags = []
    for _ in range(engine.HORIZON):
        s, *_ = engine.step(s, np.full((1, 2), 4))
        flags.append(observe(s)[0, 0, :, :, 25].all())
    assert flags.index(True) == engine.HORIZON - 40


def test_observe_into_a_buffer_equals_a_fresh_observation():
    s = engine.reset(LAYOUTS["counter_circuit"], 4, 1)
    buf = np.zeros((2, 4, 5, 8, 26), np.uint8)
    assert np.array_equal(observe(s, out=buf), observe(s))


def test_observe_rejects_a_buffer_of_the_wrong_shape():
    s = engine.reset(LAYOUTS["cramped_room"], 4, 1)
    with pytest.raises(ValueError, match="out must be"):
        observe(s, out=np.zeros((2, 4, 5, 4, 26), np.uint8))


def test_observation_is_the_encoding_table_looked_up_at_the_cell_codes():
    from ahtbench.overcooked.observe import cell_codes, encoding_table

    rng = np.random.default_rng(0)
    s = engine.reset(LAYOUTS["coordination_ring"], 8, 0)
    for _ in range(380):
        s, *_ = engine.step(s, rng.integers(0, 6, (8, 2)))
    expected = observe(s).reshape(2, 8, -1, 26)
    assert np.array_equal(encoding_table()[cell_codes(s)], expected)


@pytest.mark.parametrize("name", ["counter_circuit", "cramped_room"])
def test_observations_of_chosen_rows_are_those_rows_observations(name, monkeypatch):
    from ahtbench.overcooked.observe import cell_codes, expand_rows, observation_shape

    rng = np.random.default_rng(1)
    s = engine.reset(LAYOUTS[name], 16, 0)
    for _ in range(390):  # into the urgency steps, where the codes are offset
        s, *_ = engine.step(s, rng.integers(0, 6, (16, 2)))
    both = cell_codes(s).reshape(32, -1)
    observations = observe(s).reshape(32, *observation_shape(LAYOUTS[name]))
    rows = rng.integers(0, 32, (3, 11))
    out = np.full((3, 11, *observations.shape[1:]), 7, np.uint8)
    assert expand_rows(both, rows, out) is out
    assert np.array_equal(out, observations[rows])
    strided = np.zeros((*out.shape[:-1], 52), np.uint8)[..., ::2]  # not C-contiguous
    assert np.array_equal(expand_rows(both, rows, strided), observations[rows])
    monkeypatch.setattr("ahtbench.native.load", lambda source: None)  # no compiler
    assert np.array_equal(expand_rows(both, rows, np.zeros_like(out)), observations[rows])
    with pytest.raises(IndexError):
        expand_rows(both, np.array([32]), out[0, :1])
    with pytest.raises(ValueError):
        expand_rows(both, rows, out[0])
