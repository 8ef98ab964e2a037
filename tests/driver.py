"""A noisy greedy cook that drives engine tests into deliveries and every shaped-reward event.

It reads the engine state (tests may; agents may not) and, with probability `noise`, acts at random.
"""

from __future__ import annotations

import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import POT_EMPTY, POT_FULL, Action, CellCode, Item
from ahtbench.overcooked.layouts import Tile
from ahtbench.overcooked.paths import UNREACHABLE, action_towards, path_tables


def greedy_actions(
    state: engine.State, rng: np.random.Generator, noise: float | np.ndarray
) -> np.ndarray:
    """(B, 2) actions: fetch onions into non-full pots, plates to cooking pots, soups to serving."""
    layout = state.layout
    tables = path_tables(layout)
    pots = layout.cells_of(Tile.POT)
    status = state.cells[:, pots].astype(np.int64) - CellCode.POT  # (B, n_pots)
    out = np.empty((state.n_games, 2), np.int64)
    for player in (0, 1):
        pos, held = state.pos[:, player], state.held[:, player]
        cost = np.full((state.n_games, layout.n_cells), UNREACHABLE, np.int64)

        cooking = (status <= POT_FULL).any(axis=1)
        empty = held == Item.NOTHING
        for games, cells, usable in (
            (empty & ~cooking, layout.cells_of(Tile.ONION_PILE), True),
            (empty & cooking, layout.cells_of(Tile.PLATE_PILE), True),
            (held == Item.ONION, pots, status > POT_FULL),
            (held == Item.PLATE, pots, status <= POT_FULL),
            (held == Item.SOUP, layout.cells_of(Tile.SERVING), True),
        ):
            steps = tables.steps[cells][:, pos].T  # (B, len(cells))
            steps = np.where(usable & games[:, None], steps, UNREACHABLE)
            cost[:, cells] = np.minimum(cost[:, cells], steps)
        # Hands full and nowhere to go: put the item on a free counter.
        free = state.cells == CellCode.COUNTER
        stuck = cost.min(axis=1) >= UNREACHABLE
        cost = np.where(stuck[:, None] & free & ~empty[:, None], tables.steps[:, pos].T, cost)
        target = cost.argmin(axis=1)
        act = action_towards(tables, pos, state.facing[:, player], target)
        act = np.where(cost.min(axis=1) >= UNREACHABLE, Action.STAY, act)
        rand = rng.integers(0, 6, size=state.n_games)
        out[:, player] = np.where(rng.random(state.n_games) < noise, rand, act)
    return out


__all__ = ["greedy_actions", "POT_EMPTY"]
