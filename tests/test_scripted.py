"""The scripted chef: it decodes the observation exactly, plays every layout, hands items over
and does not lock up with its partner. The acceptance returns are in the `slow` tests."""

from dataclasses import replace

import numpy as np
import pytest

from ahtbench.agent import IdleAgent
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import POT_EMPTY, POT_FULL, Action, CellCode, Item
from ahtbench.overcooked.layouts import LAYOUTS, Tile
from ahtbench.overcooked.observe import cell_codes, observe
from ahtbench.overcooked.paths import path_tables
from ahtbench.rollout import play
from ahtbench.scripted import ChefConfig, ScriptedChef, chef_tables, decode
from tests.driver import greedy_actions

LAYOUT_NAMES = list(LAYOUTS)
# Layouts where one player can finish a soup alone, and the seats from which it can: in
# coordination_ring a partner standing on its start cell blocks the only cell next to the plates.
SOLO_SEATS = {
    "cramped_room": (0, 1),
    "asymmetric_advantages": (0, 1),
    "coordination_ring": (1,),
    "counter_circuit": (0, 1),
}


def mean_ci95(x: np.ndarray) -> tuple[float, float]:
    return float(x.mean()), float(1.96 * x.std(ddof=1) / np.sqrt(len(x)))


def cell(layout, x: int, y: int) -> int:
    return y * layout.width + x


def states_of_noisy_play(layout, n_games: int = 8, steps: int = 120, seed: int = 0):
    """States of a noisy greedy cook's games: items in hands, on counters, pots at all stages."""
    rng = np.random.default_rng(seed)
    state = engine.reset(layout, n_games, seed)
    noise = np.linspace(0.1, 0.6, n_games)
    for _ in range(steps):
        yield state
        state, *_ = engine.step(state, greedy_actions(state, rng, noise))


# --- decoding the observation ------------------------------------------------------------------


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_decode_reads_players_pots_and_counters_as_the_engine_holds_them(name):
    layout = LAYOUTS[name]
    pots = layout.cells_of(Tile.POT)
    counters = layout.tiles == Tile.COUNTER
    for state in states_of_noisy_play(layout):
        obs = observe(state)
        status = state.cells[:, pots].astype(np.int64) - CellCode.POT
        on_counter = np.where(
            counters
            & (state.cells >= CellCode.COUNTER_ONION)
            & (state.cells <= CellCode.COUNTER_SOUP),
            state.cells.astype(np.int64) - CellCode.COUNTER,
            0,
        )
        for seat in (0, 1):
            scene = decode(obs[seat], layout)
            np.testing.assert_array_equal(scene.pos, state.pos[:, seat])
            np.testing.assert_array_equal(scene.partner_pos, state.pos[:, 1 - seat])
            np.testing.assert_array_equal(scene.facing, state.facing[:, seat])
            np.testing.assert_array_equal(scene.held, state.held[:, seat])
            np.testing.assert_array_equal(scene.partner_held, state.held[:, 1 - seat])
            np.testing.assert_array_equal(
                scene.pot_onions, np.where(status >= POT_FULL, POT_EMPTY - status, 0)
            )
            np.testing.assert_array_equal(scene.pot_time, np.where(status < POT_FULL, status, 0))
            np.testing.assert_array_equal(scene.pot_ready, status == 0)
            np.testing.assert_array_equal(scene.counter_item, on_counter)
            np.testing.assert_array_equal(
                scene.empty_counter, counters & (state.cells == CellCode.COUNTER)
            )


# --- path tables -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_tables_with_nobody_in_the_way_equal_the_shared_bfs_tables(name):
    layout = LAYOUTS[name]
    np.testing.assert_array_equal(chef_tables(layout).free_steps, path_tables(layout).steps.T)


def test_walk_around_a_partner_goes_the_other_way_round_coordination_ring():
    layout = LAYOUTS["coordination_ring"]
    t = chef_tables(layout)
    serving, start, partner = cell(layout, 2, 4), cell(layout, 1, 1), cell(layout, 1, 2)
    # Down the left side: 3 moves; with the partner there, round the right side: 5.
    assert (t.free_steps[start, serving], t.steps[partner, start, serving]) == (3, 5)


# --- playing -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_two_chefs_deliver_soups_in_every_game_on_every_layout(name):
    # On forced_coordination this takes hand-offs both ways over the middle counter.
    returns = play(name, ScriptedChef(name), ScriptedChef(name), 4, seed=1).returns
    assert returns.min() >= 60


@pytest.mark.parametrize("name,seat", [(n, s) for n, seats in SOLO_SEATS.items() for s in seats])
def test_chef_alone_delivers_soups_next_to_an_idle_partner(name, seat):
    players = [IdleAgent(), IdleAgent()]
    players[seat] = ScriptedChef(name)
    assert play(name, *players, 2, seed=0).returns.min() > 0


def test_forced_coordination_left_chef_hands_onions_over_the_middle_counter():
    layout = LAYOUTS["forced_coordination"]
    middle = [cell(layout, 2, y) for y in (1, 2, 3)]
    seen = []
    play(
        layout,
        ScriptedChef(layout),
        IdleAgent(),
        1,
        seed=0,
        on_step=lambda state, _: seen.append(state.cells[0, middle].copy()),
    )
    assert (np.array(seen) == CellCode.COUNTER_ONION).any()


def test_chef_walks_around_an_idle_partner_standing_on_its_shortest_path():
    layout = LAYOUTS["coordination_ring"]
    start = engine.reset(layout, 1, 0)
    # The chef (seat 0) carries a soup; the idle partner stands on its shortest way to serving.
    state = replace(
        start,
        pos=np.array([[cell(layout, 1, 1), cell(layout, 1, 2)]]),
        held=np.array([[Item.SOUP, Item.NOTHING]]),
    )
    chef, idle = ScriptedChef(layout), IdleAgent()
    chef.reset(1, 0)
    delivered = 0.0
    for _ in range(15):
        obs = observe(state)
        state, reward, _, _ = engine.step(state, np.stack([chef.act(obs[0]), idle.act(obs[1])], 1))
        delivered += reward[0]
    assert delivered == engine.DELIVERY_REWARD


def test_chef_blocked_by_its_partner_tries_another_move():
    layout = LAYOUTS["cramped_room"]
    chef = ScriptedChef(layout)
    t = chef_tables(layout)
    me, serving = cell(layout, 1, 1), cell(layout, 3, 3)
    first = int(t.free_first[me, serving])
    partner = me + int(t.facing_delta[first])
    state = replace(
        engine.reset(layout, 1, 0),
        pos=np.array([[me, partner]]),
        held=np.array([[Item.SOUP, Item.NOTHING]]),
    )
    obs = observe(state)[0]
    chef.reset(1, 0)
    # The same observation every step: the chef's move never gets through.
    actions = [int(chef.act(obs)[0]) for _ in range(6)]
    assert actions[0] == first and any(a not in (first, Action.STAY) for a in actions[1:])


def test_chef_returns_one_int64_action_per_game():
    layout = LAYOUTS["counter_circuit"]
    obs = observe(engine.reset(layout, 5, 0))[0]
    chef = ScriptedChef(layout)
    chef.reset(5, 0)
    actions = chef.act(obs)
    assert actions.shape == (5,) and actions.dtype == np.int64 and actions.max() < 6


def test_chef_actions_are_reproducible_from_the_seed():
    layout = LAYOUTS["coordination_ring"]
    frames = [observe(s)[1] for s in states_of_noisy_play(layout, 16, steps=60)]
    runs = []
    for _ in range(2):
        chef = ScriptedChef(layout)
        chef.reset(16, 7)
        runs.append(np.stack([chef.act(obs) for obs in frames]))
    np.testing.assert_array_equal(*runs)


def test_chef_config_refuses_a_negative_horizon():
    with pytest.raises(ValueError, match="horizon"):
        ChefConfig(horizon=-1)


def test_chef_throughput_at_batch_1024(benchmark):
    """Agent-steps/s = 1024 * 20 / the mean time of one round; run with --benchmark-enable."""
    layout = LAYOUTS["counter_circuit"]
    rounds = [observe(s)[0] for s in states_of_noisy_play(layout, 1024, steps=60)][::3]
    chef = ScriptedChef(layout)
    chef.reset(1024, 0)

    def one_round():
        return [chef.act(obs) for obs in rounds]

    actions = benchmark(one_round)
    assert all(a.shape == (1024,) and 0 <= a.min() and a.max() < 6 for a in actions)


# --- acceptance (slow) -------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", LAYOUT_NAMES)
def test_two_chefs_reach_the_acceptance_return_over_100_episodes_in_both_seats(name):
    target = 180 if name == "cramped_room" else 60
    for seed in (0, 1):  # chef instances in swapped seats play different games
        returns = play(name, ScriptedChef(name), ScriptedChef(name), 100, seed).returns
        mean, _ = mean_ci95(returns)
        assert mean >= target


# --- the C chef decides as the numpy chef ------------------------------------------------------

CUSTOM_GRIDS = {
    "one_pot": "XXPXX\nO1 2O\nX   X\nXDXSX\n",
    "two_rooms": "XXXPXXXX\nO1  X 2X\nX   X  D\nX      S\nXXPXXXXX\n",
}


def _c_and_numpy_agree(layout, make, n_games=16, seed=0):
    """Play whole episodes with the C chef in seat 0 (a C chef beside it) and feed the numpy
    chef the same observations, and a third chef (C, or numpy for the second half of the games)
    their cell codes (`act_codes`): True when every action of every step matches."""
    fast, slow, coded, coded_numpy = make(True), make(False), make(True), make(False)
    partner = ScriptedChef(layout)
    state = engine.reset(layout, n_games, seed)
    for chef in (fast, slow, coded):
        chef.reset(n_games, seed + 1)
    coded_numpy.reset(n_games // 2, seed + 3)
    slow_half = make(False)
    slow_half.reset(n_games // 2, seed + 3)
    partner.reset(n_games, seed + 2)
    obs = observe(state)
    for _ in range(engine.HORIZON):
        actions = fast.act(obs[0])
        codes = cell_codes(state)[0]
        half = slice(n_games // 2, None)
        if not (
            np.array_equal(actions, slow.act(obs[0]))
            and np.array_equal(actions, coded.act_codes(codes))
            and np.array_equal(slow_half.act(obs[0][half]), coded_numpy.act_codes(codes[half]))
        ):
            return False
        state, *_ = engine.step(state, np.stack([actions, partner.act(obs[1])], axis=1))
        observe(state, out=obs)
    return True


def _chef_variants():
    from ahtbench.partners import REGISTRY

    return sorted(s.id for s in REGISTRY.select() if s.factory.startswith("ahtbench.biases:chef"))


@pytest.mark.parametrize("partner_id", _chef_variants())
def test_c_chef_decides_as_the_numpy_chef_in_every_registered_variant(partner_id, monkeypatch):
    from ahtbench.partners import REGISTRY
    from ahtbench.scripted import native_chef

    spec = REGISTRY.get_spec(partner_id)
    real_library = native_chef.library

    def make(c: bool):
        monkeypatch.setattr(native_chef, "library", real_library if c else lambda: None)
        agent = spec.make()
        monkeypatch.setattr(native_chef, "library", real_library)
        return agent

    assert _c_and_numpy_agree(LAYOUTS[spec.layout], make)


@pytest.mark.parametrize("grid", sorted(CUSTOM_GRIDS))
@pytest.mark.parametrize(
    "config",
    [
        ChefConfig(),
        ChefConfig(preference="put-onion-everywhere"),
        ChefConfig(horizon=3, anticipate=False),
        ChefConfig(latency=2, patience=1),
    ],
    ids=["chef", "scatterer", "myopic", "late"],
)
def test_c_chef_decides_as_the_numpy_chef_on_custom_grids(grid, config):
    from ahtbench.overcooked.layouts import parse_grid

    layout = parse_grid(CUSTOM_GRIDS[grid], grid)
    assert _c_and_numpy_agree(layout, lambda c: ScriptedChef(layout, config, native=c))


def test_chef_runs_its_c_step_where_a_c_compiler_exists():
    import os
    import shutil

    from ahtbench.scripted import implementation

    assert implementation() == "c" or shutil.which(os.environ.get("CC", "cc")) is None
