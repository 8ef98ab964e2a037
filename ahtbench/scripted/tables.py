"""Per-layout path and cell-kind tables of the scripted chef, built once (`chef_tables`)."""

from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from ahtbench.overcooked.engine import DIRECTION_XY, Action
from ahtbench.overcooked.layouts import Layout, Tile
from ahtbench.overcooked.paths import UNREACHABLE, path_tables

# Extra cost of a path through the partner's cell, used only where no path around it exists: any
# other sub-task is preferred, and a myopic chef does not see such a target at all.
_THROUGH_PARTNER = 1000


class _Kind(IntEnum):
    """What the chef may interact with in a cell; a counter's kind says what lies on it."""

    OTHER = 0  # floor, and pots (handled apart)
    ONION_PILE = 1
    PLATE_PILE = 2
    POT = 3
    SERVING = 4
    COUNTER = 5  # COUNTER + Item: a counter carrying that item
    COUNTER_ONION = 6
    COUNTER_PLATE = 7
    COUNTER_SOUP = 8


_N_KINDS = len(_Kind)


@dataclass(frozen=True, eq=False)
class ChefTables:
    """Per-layout tables of the chef, built once (`chef_tables`). N = H * W cells.

    Attributes:
        kind: (N,) int64 `_Kind` of each cell, counters as empty ones.
        pot_index: (N,) int64 index of each pot cell in `pots`, -1 elsewhere.
        steps: (N, N, N) int64: steps[c, s, t] moves from cell s until next to tile t when cell c
            (the partner's) is blocked; a path through c costs `_THROUGH_PARTNER` more and is used
            only where no path around exists; UNREACHABLE where t cannot be reached at all.
        first: (N, N, N) int8: the `Action` that starts that walk (the turn towards t once next to
            it).
        free_steps, free_first: (N, N) int64: [s, t] as `steps` and `first` with nobody in the way.
        facing_delta: (4,) int64 flat offset of the faced cell per `Direction`.
        near: (N, N) bool: cells at Manhattan distance at most 1.
        pots: (P,) int64 flat pot cells.
        is_*: (N,) bool cell kinds; reach_*: (N,) bool: from floor cell s the player can reach at
            least one tile of that kind.
    """

    kind: np.ndarray
    pot_index: np.ndarray
    steps: np.ndarray
    first: np.ndarray
    free_steps: np.ndarray
    free_first: np.ndarray
    facing_delta: np.ndarray
    near: np.ndarray
    pots: np.ndarray
    is_floor: np.ndarray
    is_counter: np.ndarray
    is_pot: np.ndarray
    is_onion_pile: np.ndarray
    is_plate_pile: np.ndarray
    is_serving: np.ndarray
    reach_pot: np.ndarray
    reach_serving: np.ndarray


def _bfs(layout: Layout, blocked: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Shortest walks as in `paths.path_tables`, with one extra floor cell blocked.

    Returns:
        (steps, first): (N, N) arrays indexed [target, start], like `PathTables`.
    """
    w, n = layout.width, layout.n_cells
    floor = layout.tiles == Tile.FLOOR
    if blocked is not None:
        floor = floor.copy()
        floor[blocked] = False
    deltas = DIRECTION_XY[:, 1] * w + DIRECTION_XY[:, 0]
    steps = np.full((n, n), UNREACHABLE, np.int64)
    first = np.full((n, n), Action.STAY, np.int64)

    def adjacent(a: int, b: int) -> bool:
        return 0 <= a < n and abs(a % w - b % w) + abs(a // w - b // w) == 1

    for target in np.flatnonzero(layout.tiles != Tile.FLOOR):
        queue: deque[int] = deque()
        for d, delta in enumerate(deltas):
            s = target - delta
            if adjacent(s, target) and floor[s]:
                steps[target, s], first[target, s] = 0, d
                queue.append(s)
        while queue:
            s = queue.popleft()
            for d, delta in enumerate(deltas):
                prev = s - delta
                if adjacent(prev, s) and floor[prev] and steps[target, prev] == UNREACHABLE:
                    steps[target, prev], first[target, prev] = steps[target, s] + 1, d
                    queue.append(prev)
    return steps, first


@functools.cache
def chef_tables(layout: Layout) -> ChefTables:
    """Build (once per layout) the path and cell-kind tables the chef plans with."""
    free = path_tables(layout)
    n, w = layout.n_cells, layout.width
    free_steps = np.asarray(free.steps)
    steps = np.empty((n, n, n), np.int64)
    first = np.empty((n, n, n), np.int8)
    for c in range(n):
        if layout.tiles[c] != Tile.FLOOR:
            around_s, around_f = free_steps, np.asarray(free.first_action)
        else:
            around_s, around_f = _bfs(layout, blocked=c)
        through = (around_s >= UNREACHABLE) & (free_steps < UNREACHABLE)
        s = np.where(through, free_steps + _THROUGH_PARTNER, around_s)
        f = np.where(through, free.first_action, around_f)
        steps[c], first[c] = s.T, f.T
    xy = np.stack([np.arange(n) % w, np.arange(n) // w], axis=1)
    near = np.abs(xy[:, None] - xy[None]).sum(axis=2) <= 1
    tiles = layout.tiles

    def kind(tile: Tile) -> np.ndarray:
        return tiles == tile

    def reach(tile: Tile) -> np.ndarray:
        return (free_steps[kind(tile)] < UNREACHABLE).any(axis=0)

    pot_index = np.full(n, -1, np.int64)
    pot_index[layout.cells_of(Tile.POT)] = np.arange(len(layout.cells_of(Tile.POT)))
    kinds = np.full(n, _Kind.OTHER, np.int64)
    for tile, k in (
        (Tile.ONION_PILE, _Kind.ONION_PILE),
        (Tile.PLATE_PILE, _Kind.PLATE_PILE),
        (Tile.POT, _Kind.POT),
        (Tile.SERVING, _Kind.SERVING),
        (Tile.COUNTER, _Kind.COUNTER),
    ):
        kinds[tiles == tile] = k
    tables = ChefTables(
        kind=kinds,
        pot_index=pot_index,
        steps=steps,
        first=first,
        free_steps=np.ascontiguousarray(free_steps.T),
        free_first=np.ascontiguousarray(np.asarray(free.first_action).T),
        facing_delta=np.asarray(free.facing_delta),
        near=near,
        pots=layout.cells_of(Tile.POT),
        is_floor=kind(Tile.FLOOR),
        is_counter=kind(Tile.COUNTER),
        is_pot=kind(Tile.POT),
        is_onion_pile=kind(Tile.ONION_PILE),
        is_plate_pile=kind(Tile.PLATE_PILE),
        is_serving=kind(Tile.SERVING),
        reach_pot=reach(Tile.POT),
        reach_serving=reach(Tile.SERVING),
    )
    for a in vars(tables).values():
        a.setflags(write=False)
    return tables
