"""Bias wrappers on any agent (slowed, delayed, noisy) and the biased chef variants."""

import numpy as np
import pytest

from ahtbench.agent import IdleAgent, RandomAgent
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import POT_EMPTY, Action, CellCode, Item
from ahtbench.overcooked.layouts import LAYOUTS, Tile
from ahtbench.overcooked.observe import observe
from ahtbench.partners import biases
from ahtbench.partners.biases import (
    Delayed,
    Noisy,
    Slowed,
    chef,
    delayed,
    myopic,
    noisy,
    preferring,
    slowed,
)
from ahtbench.rollout import play
from ahtbench.scripted import ScriptedChef
from tests.test_scripted import mean_ci95

STAY = int(Action.STAY)
OBS_SHAPE = (4, 4, 5, 26)  # four games of cramped_room


class Probe:
    """Answers action 1 in every game and keeps a copy of every observation and reset."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []
        self.resets: list[tuple[int, int]] = []

    def reset(self, n_games: int, seed: int) -> None:
        self.resets.append((n_games, seed))

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(obs))
        return np.ones(obs.shape[0], np.int64)


def steps_of_one_buffer(n: int):
    """Observations of n steps written into one reused buffer, as the engine does."""
    buffer = np.zeros(OBS_SHAPE, np.uint8)
    for t in range(n):
        buffer[...] = t
        yield t, buffer


# --- slowed ------------------------------------------------------------------------------------


def test_slowed_with_p_0_always_stays():
    agent = slowed(RandomAgent(), 0.0)
    agent.reset(100, 0)
    assert (agent.act(np.zeros((100, 4, 5, 26), np.uint8)) == STAY).all()


def test_slowed_with_p_1_acts_as_the_wrapped_agent():
    wrapped, plain = slowed(RandomAgent(), 1.0), RandomAgent()
    wrapped.reset(50, 3)
    plain.reset(50, wrapped_seed(3))
    obs = np.zeros((50, 4, 5, 26), np.uint8)
    np.testing.assert_array_equal(wrapped.act(obs), plain.act(obs))


def wrapped_seed(seed: int) -> int:
    return int(np.random.SeedSequence(seed).generate_state(2)[1])


def test_slowed_acts_in_about_a_share_p_of_the_games():
    agent = slowed(Probe(), 0.3)
    agent.reset(10_000, 0)
    acted = (agent.act(np.zeros((10_000, 4, 5, 26), np.uint8)) != STAY).mean()
    assert abs(acted - 0.3) < 0.02


def test_slowed_refuses_a_probability_above_1():
    with pytest.raises(ValueError, match="probability"):
        Slowed(IdleAgent(), 1.5)


# --- delayed -----------------------------------------------------------------------------------


def test_delayed_stays_for_the_first_k_steps():
    agent = delayed(Probe(), 3)
    agent.reset(4, 0)
    first = [agent.act(obs).copy() for _, obs in steps_of_one_buffer(3)]
    assert all((a == STAY).all() for a in first) and agent.agent.seen == []


def test_delayed_acts_on_the_observation_from_k_steps_earlier_although_the_buffer_is_reused():
    probe = Probe()
    agent = delayed(probe, 3)
    agent.reset(4, 0)
    for _, obs in steps_of_one_buffer(10):
        agent.act(obs)
    assert [int(o[0, 0, 0, 0]) for o in probe.seen] == list(range(7))


def test_delayed_forgets_old_observations_on_reset():
    probe = Probe()
    agent = delayed(probe, 2)
    agent.reset(4, 0)
    for _, obs in steps_of_one_buffer(5):
        agent.act(obs)
    agent.reset(4, 1)
    actions = [agent.act(obs).copy() for _, obs in steps_of_one_buffer(2)]
    assert all((a == STAY).all() for a in actions) and len(probe.seen) == 3


def test_delayed_by_0_is_the_wrapped_agent():
    probe = Probe()
    agent = delayed(probe, 0)
    agent.reset(4, 0)
    agent.act(np.full(OBS_SHAPE, 7, np.uint8))
    assert int(probe.seen[0][0, 0, 0, 0]) == 7


def test_delayed_refuses_a_fractional_delay():
    with pytest.raises(ValueError, match="whole number"):
        Delayed(IdleAgent(), 1.5)


# --- noisy -------------------------------------------------------------------------------------


def test_noisy_with_epsilon_0_acts_as_the_wrapped_agent():
    agent = noisy(Probe(), 0.0)
    agent.reset(100, 0)
    assert (agent.act(np.zeros((100, 4, 5, 26), np.uint8)) == 1).all()


def test_noisy_with_epsilon_1_takes_every_action():
    agent = noisy(Probe(), 1.0)
    agent.reset(1000, 0)
    assert set(agent.act(np.zeros((1000, 4, 5, 26), np.uint8))) == set(range(6))


def test_noisy_refuses_a_negative_epsilon():
    with pytest.raises(ValueError, match="probability"):
        Noisy(IdleAgent(), -0.1)


# --- all wrappers ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "wrap",
    [lambda a: slowed(a, 0.5), lambda a: delayed(a, 2), lambda a: noisy(a, 0.5)],
    ids=["slowed", "delayed", "noisy"],
)
def test_wrapper_resets_the_wrapped_agent_for_the_same_number_of_games(wrap):
    probe = Probe()
    wrap(probe).reset(6, 11)
    assert [n for n, _ in probe.resets] == [6]


@pytest.mark.parametrize(
    "wrap", [lambda a: slowed(a, 0.5), lambda a: noisy(a, 0.5)], ids=["slowed", "noisy"]
)
def test_wrapper_with_the_same_seed_gives_the_same_actions(wrap):
    obs = np.zeros((64, 4, 5, 26), np.uint8)
    runs = []
    for _ in range(2):
        agent = wrap(RandomAgent())
        agent.reset(64, 5)
        runs.append(agent.act(obs))
    np.testing.assert_array_equal(*runs)


# --- chef variants -----------------------------------------------------------------------------


def held_by_seat0(layout: str, seat0, seat1, n_games: int = 2) -> np.ndarray:
    """(steps, B) items in seat 0's hands over one batch of episodes."""
    held = []
    play(
        layout,
        seat0,
        seat1,
        n_games,
        seed=0,
        on_step=lambda state, _: held.append(state.held[:, 0].copy()),
    )
    return np.array(held)


def test_onion_only_chef_never_holds_a_plate_or_soup():
    held = held_by_seat0(
        "cramped_room", preferring("cramped_room", "onion-only"), ScriptedChef("cramped_room")
    )
    assert (held == Item.ONION).any() and not np.isin(held, [Item.PLATE, Item.SOUP]).any()


def test_dish_only_chef_never_holds_an_onion():
    held = held_by_seat0(
        "cramped_room", preferring("cramped_room", "dish-only"), ScriptedChef("cramped_room")
    )
    assert (held == Item.SOUP).any() and not (held == Item.ONION).any()


@pytest.mark.parametrize(
    "preference,code",
    [
        ("put-onion-everywhere", CellCode.COUNTER_ONION),
        ("put-dish-everywhere", CellCode.COUNTER_PLATE),
    ],
)
def test_put_everywhere_chef_fills_counters_and_never_a_pot(preference, code):
    layout = LAYOUTS["counter_circuit"]
    last = []
    play(
        layout,
        preferring(layout, preference),
        IdleAgent(),
        2,
        seed=0,
        on_step=lambda state, _: last.append(state.cells.copy()),
    )
    cells = last[-1]
    pots = cells[:, layout.cells_of(Tile.POT)]
    assert (cells == code).sum(axis=1).min() >= 3 and (pots == CellCode.POT + POT_EMPTY).all()


def test_myopic_chef_with_no_subtask_in_sight_wanders():
    layout = LAYOUTS["counter_circuit"]
    obs = observe(engine.reset(layout, 64, 0))[1]  # seat 1: the onion piles are 2 steps away
    short, full = myopic(layout, 1), ScriptedChef(layout)
    short.reset(64, 0)
    full.reset(64, 0)
    assert len(set(short.act(obs))) >= 3 and len(set(full.act(obs))) == 1


def test_chef_factory_wraps_innermost_noise_then_delay_then_slowing():
    agent = chef("cramped_room", epsilon=0.1, delay=2, p_act=0.5)
    assert (
        isinstance(agent, Slowed)
        and isinstance(agent.agent, Delayed)
        and isinstance(agent.agent.agent, Noisy)
    )


def test_chef_factory_with_a_delay_tells_the_chef_its_latency():
    agent = chef("cramped_room", delay=3)
    assert agent.agent.config.latency == 3


def test_chef_factory_without_biases_is_the_plain_chef():
    agent = biases.chef("cramped_room")
    assert isinstance(agent, ScriptedChef) and agent.config.horizon is None


# --- acceptance (slow) -------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", list(LAYOUTS))
@pytest.mark.parametrize("bias", [{"p_act": 0.5}, {"delay": 3}], ids=["slowed-0.5", "delayed-3"])
def test_biased_partner_scores_below_the_chef_with_95_percent_intervals_apart(name, bias):
    def both_seats(make):
        return np.concatenate(
            [
                play(name, make(), ScriptedChef(name), 100, 0).returns,
                play(name, ScriptedChef(name), make(), 100, 1).returns,
            ]
        )

    biased_mean, biased_ci = mean_ci95(both_seats(lambda: chef(name, **bias)))
    unbiased_mean, unbiased_ci = mean_ci95(both_seats(lambda: ScriptedChef(name)))
    assert biased_mean + biased_ci < unbiased_mean - unbiased_ci
