"""Facts of the dynamics, one per test (the full JaxMARL comparison is in test_parity.py)."""

from dataclasses import replace

import numpy as np
import pytest

from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import (
    HORIZON,
    POT_EMPTY,
    POT_FULL,
    Action,
    CellCode,
    Direction,
    Item,
)
from ahtbench.overcooked.layouts import LAYOUTS, parse_grid

U, D, R, L, S, INTERACT = (int(a) for a in Action)

# Player 0 starts under the pot, player 1 next to the serving spot's column.
KITCHEN = parse_grid(
    """
XXPXX
O1 2O
X   X
XDXSX
""",
    "test_kitchen",
)


def cell(x: int, y: int, layout=KITCHEN) -> int:
    return y * layout.width + x


def state_with(
    pos=((1, 1), (3, 1)),
    facing=(Direction.UP, Direction.UP),
    held=(0, 0),
    cells: dict | None = None,
    time: int = 0,
    layout=KITCHEN,
) -> engine.State:
    s = engine.reset(layout, 1, 0)
    c = s.cells.copy()
    for (x, y), code in (cells or {}).items():
        c[0, cell(x, y, layout)] = code
    return replace(
        s,
        pos=np.array([[cell(*p, layout) for p in pos]]),
        facing=np.array([facing]),
        held=np.array([held]),
        cells=c,
        time=np.array([time]),
    )


def act(state, a0, a1=S):
    return engine.step(state, np.array([[a0, a1]]))


POT = (2, 0)
POT_CELL = cell(*POT)


def test_move_steps_onto_free_floor_and_turns():
    s, *_ = act(state_with(), D)
    assert s.pos[0, 0] == cell(1, 2) and s.facing[0, 0] == Direction.DOWN


def test_blocked_move_turns_without_moving():
    s, *_ = act(state_with(facing=(Direction.DOWN, Direction.UP)), U)
    assert s.pos[0, 0] == cell(1, 1) and s.facing[0, 0] == Direction.UP


def test_players_moving_onto_the_same_cell_both_stay():
    s, *_ = act(state_with(pos=((1, 1), (3, 1))), R, L)
    assert (s.pos[0] == [cell(1, 1), cell(3, 1)]).all()


def test_players_cannot_swap_cells():
    s, *_ = act(state_with(pos=((1, 1), (2, 1))), R, L)
    assert (s.pos[0] == [cell(1, 1), cell(2, 1)]).all()


def test_moving_into_a_standing_player_is_blocked():
    s, *_ = act(state_with(pos=((1, 1), (2, 1))), R, S)
    assert s.pos[0, 0] == cell(1, 1)


def test_a_player_may_step_into_the_cell_its_partner_leaves():
    # JaxMARL compares targets with current cells only to forbid swaps.
    s, *_ = act(state_with(pos=((1, 1), (2, 1))), R, R)
    assert (s.pos[0] == [cell(2, 1), cell(3, 1)]).all()


def test_interact_with_onion_pile_takes_an_onion():
    s, *_ = act(state_with(facing=(Direction.LEFT, Direction.UP)), INTERACT)
    assert s.held[0, 0] == Item.ONION


def test_onion_into_pot_gives_shaped_reward_three():
    s, reward, shaped, _ = act(state_with(pos=((2, 1), (3, 1)), held=(Item.ONION, 0)), INTERACT)
    assert shaped[0, 0] == 3 and reward[0] == 0
    assert s.cells[0, POT_CELL] == CellCode.POT + POT_EMPTY - 1 and s.held[0, 0] == Item.NOTHING


def test_pot_starts_cooking_at_three_onions():
    s = state_with(
        pos=((2, 1), (3, 1)), held=(Item.ONION, 0), cells={POT: CellCode.POT + POT_FULL + 1}
    )
    s, *_ = act(s, INTERACT)
    assert s.cells[0, POT_CELL] == CellCode.POT + POT_FULL - 1


def test_soup_is_ready_twenty_steps_after_the_third_onion():
    s = state_with(
        pos=((2, 1), (3, 1)), held=(Item.ONION, 0), cells={POT: CellCode.POT + POT_FULL + 1}
    )
    s, *_ = act(s, INTERACT)
    for _ in range(POT_FULL - 1):
        assert s.cells[0, POT_CELL] != CellCode.POT
        s, *_ = act(s, S)
    assert s.cells[0, POT_CELL] == CellCode.POT


def test_full_pot_refuses_a_fourth_onion():
    s = state_with(pos=((2, 1), (3, 1)), held=(Item.ONION, 0), cells={POT: CellCode.POT + 10})
    s2, _, shaped, _ = act(s, INTERACT)
    assert s2.held[0, 0] == Item.ONION and shaped[0, 0] == 0


def test_plate_takes_ready_soup_with_shaped_reward_five():
    s = state_with(pos=((2, 1), (3, 1)), held=(Item.PLATE, 0), cells={POT: CellCode.POT})
    s, _, shaped, _ = act(s, INTERACT)
    assert s.held[0, 0] == Item.SOUP and shaped[0, 0] == 5
    assert s.cells[0, POT_CELL] == CellCode.POT + POT_EMPTY


def test_delivering_soup_rewards_twenty():
    s = state_with(pos=((1, 1), (3, 2)), facing=(Direction.UP, Direction.DOWN), held=(0, Item.SOUP))
    s, reward, shaped, _ = act(s, S, INTERACT)
    assert reward[0] == 20 and s.held[0, 1] == Item.NOTHING and shaped[0, 1] == 0


def test_item_drops_on_empty_counter_and_can_be_taken_back():
    s = state_with(
        pos=((1, 2), (3, 1)), facing=(Direction.LEFT, Direction.UP), held=(Item.ONION, 0)
    )
    s, *_ = act(s, INTERACT)
    assert s.cells[0, cell(0, 2)] == CellCode.COUNTER_ONION and s.held[0, 0] == Item.NOTHING
    s, *_ = act(s, INTERACT)
    assert s.cells[0, cell(0, 2)] == CellCode.COUNTER and s.held[0, 0] == Item.ONION


def test_plate_pickup_with_a_cooking_pot_gives_shaped_reward_three():
    s = state_with(
        pos=((1, 2), (3, 1)), facing=(Direction.DOWN, Direction.UP), cells={POT: CellCode.POT + 5}
    )
    s, _, shaped, _ = act(s, INTERACT)
    assert s.held[0, 0] == Item.PLATE and shaped[0, 0] == 3


def test_plate_pickup_with_only_empty_pots_gives_no_reward():
    s = state_with(pos=((1, 2), (3, 1)), facing=(Direction.DOWN, Direction.UP))
    _, _, shaped, _ = act(s, INTERACT)
    assert shaped[0, 0] == 0


def test_plate_pickup_gives_no_reward_while_a_plate_lies_on_a_counter():
    s = state_with(
        pos=((1, 2), (3, 1)),
        facing=(Direction.DOWN, Direction.UP),
        cells={POT: CellCode.POT + 5, (0, 2): CellCode.COUNTER_PLATE},
    )
    _, _, shaped, _ = act(s, INTERACT)
    assert shaped[0, 0] == 0


def test_plate_pickup_gives_no_reward_when_partner_already_holds_a_plate():
    s = state_with(
        pos=((1, 2), (3, 1)),
        facing=(Direction.DOWN, Direction.UP),
        held=(0, Item.PLATE),
        cells={POT: CellCode.POT + 5},
    )
    _, _, shaped, _ = act(s, INTERACT)
    assert shaped[0, 0] == 0


def test_player_zero_interacts_first_on_a_shared_counter():
    # Both face the counter between them.
    layout = parse_grid(
        """
        XXPXX
        O1X2O
        X   X
        XDXSX
    """,
        "shared_counter",
    )
    s = state_with(
        pos=((1, 1), (3, 1)),
        facing=(Direction.RIGHT, Direction.LEFT),
        held=(Item.ONION, Item.PLATE),
        layout=layout,
    )
    s, *_ = act(s, INTERACT, INTERACT)
    # Player 0 put the onion down first, so player 1 found the counter full and kept the plate.
    assert s.cells[0, cell(2, 1, layout)] == CellCode.COUNTER_ONION
    assert s.held[0, 0] == Item.NOTHING and s.held[0, 1] == Item.PLATE


def test_episode_is_done_after_exactly_400_steps():
    s = engine.reset(KITCHEN, 3, 0)
    for t in range(HORIZON):
        s, _, _, done = engine.step(s, np.full((3, 2), S))
        assert done.all() == (t == HORIZON - 1)


def test_reset_is_deterministic_given_the_seed():
    a, b = engine.reset(KITCHEN, 64, 7), engine.reset(KITCHEN, 64, 7)
    assert (a.facing == b.facing).all()


def test_reset_draws_all_four_start_facings():
    assert set(np.unique(engine.reset(KITCHEN, 256, 0).facing)) == {0, 1, 2, 3}


def test_step_does_not_modify_the_input_state():
    s = state_with(pos=((2, 1), (3, 1)), held=(Item.ONION, 0))
    before = s.cells.copy(), s.held.copy(), s.pos.copy()
    act(s, INTERACT, R)
    assert (
        (s.cells == before[0]).all() and (s.held == before[1]).all() and (s.pos == before[2]).all()
    )


@pytest.mark.parametrize(
    "actions,message",
    [
        (np.zeros((2, 2), np.int64), r"shape \(1, 2\)"),
        (np.zeros((1, 3), np.int64), r"shape \(1, 2\)"),
        (np.zeros((1, 2), np.float32), r"integers"),
        (np.array([[0, 6]]), r"\[0, 6\).*got 6"),
        (np.array([[-1, 0]]), r"got -1"),
    ],
)
def test_bad_actions_raise_value_error_saying_which(actions, message):
    with pytest.raises(ValueError, match=message):
        engine.step(state_with(), actions)


def test_state_of_4096_counter_circuit_games_is_under_50_mb():
    assert engine.reset(LAYOUTS["counter_circuit"], 4096, 0).nbytes < 50e6


@pytest.mark.parametrize("name", LAYOUTS)
def test_random_play_keeps_players_on_distinct_floor_cells(name):
    layout = LAYOUTS[name]
    rng = np.random.default_rng(0)
    s = engine.reset(layout, 32, 0)
    for _ in range(HORIZON):
        s, *_ = engine.step(s, rng.integers(0, 6, (32, 2)))
        assert (s.pos[:, 0] != s.pos[:, 1]).all()
        assert (layout.tiles[s.pos] == 0).all()


def test_selecting_games_keeps_their_rows():
    s = engine.reset(KITCHEN, 5, 3)
    sub = s[np.array([False, True, False, True, False])]
    assert sub.n_games == 2 and (sub.facing == s.facing[[1, 3]]).all()
