"""Batched classic Overcooked dynamics in numpy, step for step identical to JaxMARL 0.2.0.

A `State` holds B games as a struct of arrays with a leading batch dimension; `reset` and `step`
are vectorised over the batch (the only Python loop is over the two players, whose interactions
JaxMARL resolves in order: player 0 first, then player 1 on the map player 0 left).

Every cell's content is one small integer code (`CellCode`), so an interaction is a table lookup
indexed by (held item, cell code). The tables are built once from the rules below, which restate
JaxMARL's `step_agents` / `process_interact`:

* Movement: a move action turns the player to face that way and steps forward unless the cell
  ahead is not floor. If both players would end on the same cell, or would swap cells, neither
  moves. Turning happens even when the step is blocked.
* Interact acts on the cell the player faced before this step's turn (a player that interacts
  does not move or turn, so this is simply the faced cell).
  - empty hands: take an item from a counter, an onion from an onion pile, a plate from a
    plate pile;
  - onion: drop it on an empty counter, or put it in a pot with fewer than 3 onions (shaped +3);
  - plate: drop it on an empty counter, or take the soup of a ready pot (shaped +5);
  - soup: drop it on an empty counter, or deliver it at a serving spot (reward +20).
  Taking a plate earns shaped +3 only when no plate lies on any counter (the one being taken
  counts) and fewer plates are held than pots are non-empty, as in JaxMARL.
* Pots use JaxMARL's status countdown: 23 empty, 22/21 one/two onions, 20 full; a status in
  1..20 counts down by one at the end of every step, so the third onion starts cooking at once
  and the soup is ready (status 0) 20 steps later.
* Episodes last exactly `HORIZON` = 400 steps; `done` is true after the 400th step.

`step` runs engine.c, the same rules one game at a time in C, where it can be built
(`ahtbench.native`), and the numpy code below otherwise; the tests check that both agree.
"""

from __future__ import annotations

import ctypes
import functools
from ctypes import c_float, c_int, c_long, c_void_p
from dataclasses import dataclass, replace
from enum import IntEnum
from pathlib import Path

import numpy as np

from ahtbench import native
from ahtbench.overcooked.layouts import Layout, Tile

HORIZON = 400
DELIVERY_REWARD = 20
ONION_IN_POT_REWARD = 3
PLATE_PICKUP_REWARD = 3
SOUP_PICKUP_REWARD = 5

POT_EMPTY = 23
POT_FULL = 20
POT_READY = 0
ONIONS_PER_SOUP = 3


class Action(IntEnum):
    """JaxMARL's action order."""

    UP = 0
    DOWN = 1
    RIGHT = 2
    LEFT = 3
    STAY = 4
    INTERACT = 5


N_ACTIONS = len(Action)


class Direction(IntEnum):
    """Facing; the move action of the same number turns a player this way."""

    UP = 0
    DOWN = 1
    RIGHT = 2
    LEFT = 3


DIRECTION_XY = np.array([(0, -1), (0, 1), (1, 0), (-1, 0)], dtype=np.int64)


class Item(IntEnum):
    """What a player holds or a counter carries. SOUP is a plated soup (JaxMARL's "dish")."""

    NOTHING = 0
    ONION = 1
    PLATE = 2
    SOUP = 3


class CellCode(IntEnum):
    """The dynamic content of one cell; pots are `POT + status` for status 0..23."""

    FLOOR = 0
    COUNTER = 1  # empty; COUNTER + Item is a counter carrying that item
    COUNTER_ONION = 2
    COUNTER_PLATE = 3
    COUNTER_SOUP = 4
    ONION_PILE = 5
    PLATE_PILE = 6
    SERVING = 7
    POT = 8


N_CELL_CODES = CellCode.POT + POT_EMPTY + 1  # 32

_TILE_TO_CODE = {
    Tile.FLOOR: CellCode.FLOOR,
    Tile.COUNTER: CellCode.COUNTER,
    Tile.ONION_PILE: CellCode.ONION_PILE,
    Tile.PLATE_PILE: CellCode.PLATE_PILE,
    Tile.POT: CellCode.POT + POT_EMPTY,
    Tile.SERVING: CellCode.SERVING,
}


@dataclass(frozen=True, eq=False)
class State:
    """B games. Arrays are never modified in place: `step` returns a new State.

    Attributes:
        layout: the kitchen all B games are played in.
        pos: (B, 2) int64 flat cell index (y * W + x) of player 0 and player 1.
        facing: (B, 2) int64 `Direction` of each player.
        held: (B, 2) int64 `Item` each player holds.
        cells: (B, H * W) uint8 `CellCode` of every cell (players are not drawn in it).
        time: (B,) int64 steps already taken in the episode.
    """

    layout: Layout
    pos: np.ndarray
    facing: np.ndarray
    held: np.ndarray
    cells: np.ndarray
    time: np.ndarray

    @property
    def n_games(self) -> int:
        return self.pos.shape[0]

    def __getitem__(self, games) -> State:
        """The sub-batch of games selected by an index, slice or mask (always 2-D arrays)."""
        games = np.arange(self.n_games)[games].reshape(-1)
        return replace(
            self,
            pos=self.pos[games],
            facing=self.facing[games],
            held=self.held[games],
            cells=self.cells[games],
            time=self.time[games],
        )

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.pos, self.facing, self.held, self.cells, self.time))


@dataclass(frozen=True)
class _Rules:
    """Per-layout lookup tables, built once and cached on the (hashable) layout."""

    blocked: np.ndarray  # (H*W,) bool: cell is not floor
    move_delta: np.ndarray  # (N_ACTIONS,) flat offset of each action (0 for stay/interact)
    facing_delta: np.ndarray  # (4,) flat offset of the faced cell
    pot_cells: np.ndarray  # (n_pots,) flat indices
    initial_cells: np.ndarray  # (H*W,) uint8 cell codes at reset


def _interaction_tables():
    """Tables indexed by held * N_CELL_CODES + cell code: the outcome of one interact."""
    n = len(Item) * N_CELL_CODES
    new_held = np.zeros(n, np.int64)
    new_cell = np.zeros(n, np.uint8)
    reward = np.zeros(n, np.float32)
    shaped = np.zeros(n, np.float32)
    takes_plate = np.zeros(n, bool)
    for held in Item:
        for code in range(N_CELL_CODES):
            k = held * N_CELL_CODES + code
            new_held[k], new_cell[k] = held, code
            counter_item = (
                code - CellCode.COUNTER
                if CellCode.COUNTER <= code <= CellCode.COUNTER_SOUP
                else None
            )
            status = code - CellCode.POT if code >= CellCode.POT else None
            if held == Item.NOTHING:
                if counter_item:  # a non-empty counter
                    new_held[k], new_cell[k] = counter_item, CellCode.COUNTER
                    takes_plate[k] = counter_item == Item.PLATE
                elif code == CellCode.ONION_PILE:
                    new_held[k] = Item.ONION
                elif code == CellCode.PLATE_PILE:
                    new_held[k] = Item.PLATE
                    takes_plate[k] = True
            elif code == CellCode.COUNTER:  # drop anything on an empty counter
                new_held[k], new_cell[k] = Item.NOTHING, CellCode.COUNTER + held
            elif held == Item.ONION and status is not None and status > POT_FULL:
                new_held[k], new_cell[k] = Item.NOTHING, code - 1
                shaped[k] = ONION_IN_POT_REWARD
            elif held == Item.PLATE and status == POT_READY:
                new_held[k], new_cell[k] = Item.SOUP, CellCode.POT + POT_EMPTY
                shaped[k] = SOUP_PICKUP_REWARD
            elif held == Item.SOUP and code == CellCode.SERVING:
                new_held[k] = Item.NOTHING
                reward[k] = DELIVERY_REWARD
    cook = np.arange(N_CELL_CODES, dtype=np.uint8)
    cooking = np.arange(CellCode.POT + POT_READY + 1, CellCode.POT + POT_FULL + 1)
    cook[cooking] -= 1
    tables = (new_held, new_cell, reward, shaped, takes_plate, cook)
    for t in tables:
        t.setflags(write=False)
    return tables


_NEW_HELD, _NEW_CELL, _REWARD, _SHAPED, _TAKES_PLATE, _COOK = _interaction_tables()


@functools.cache
def rules(layout: Layout) -> _Rules:
    w = layout.width
    codes = np.array([_TILE_TO_CODE[Tile(t)] for t in layout.tiles], dtype=np.uint8)
    move = np.zeros(N_ACTIONS, np.int64)
    facing = DIRECTION_XY[:, 1] * w + DIRECTION_XY[:, 0]
    move[:4] = facing
    tables = _Rules(
        blocked=layout.tiles != Tile.FLOOR,
        move_delta=move,
        facing_delta=facing,
        pot_cells=layout.cells_of(Tile.POT),
        initial_cells=codes,
    )
    for t in (tables.blocked, tables.move_delta, tables.facing_delta, tables.pot_cells, codes):
        t.setflags(write=False)
    return tables


def reset(layout: Layout, n_games: int, seed: int | np.random.Generator) -> State:
    """B new games: players on their start cells facing uniformly random directions (as JaxMARL
    with random_reset=False), empty hands, empty pots and counters, time 0.

    Args:
        layout: the kitchen.
        n_games: B, the batch size (>= 1).
        seed: an int seed or a numpy Generator; the same seed gives the same state.
    """
    if int(n_games) < 1:
        raise ValueError(f"n_games must be at least 1, got {n_games}")
    rng = np.random.default_rng(seed)
    n = int(n_games)
    r = rules(layout)
    return State(
        layout=layout,
        pos=np.tile(np.array(layout.starts, np.int64), (n, 1)),
        facing=rng.integers(0, 4, size=(n, 2), dtype=np.int64),
        held=np.zeros((n, 2), np.int64),
        cells=np.tile(r.initial_cells, (n, 1)),
        time=np.zeros(n, np.int64),
    )


def check_actions(actions, n_games: int) -> np.ndarray:
    """Validate joint actions and return them as an int64 (B, 2) array.

    Raises:
        ValueError: wrong shape, a non-integer dtype, or a value outside [0, 6); says which.
    """
    a = np.asarray(actions)
    if a.shape != (n_games, 2):
        raise ValueError(f"actions must have shape ({n_games}, 2) (games, players); got {a.shape}")
    if a.dtype.kind not in "iu":
        raise ValueError(f"actions must be integers in [0, {N_ACTIONS}); got dtype {a.dtype}")
    if a.size and (a.min() < 0 or a.max() >= N_ACTIONS):
        bad = a[(a < 0) | (a >= N_ACTIONS)][0]
        raise ValueError(f"actions must lie in [0, {N_ACTIONS}) (0 up .. 5 interact); got {bad}")
    return a.astype(np.int64, copy=False)


def step(state: State, actions) -> tuple[State, np.ndarray, np.ndarray, np.ndarray]:
    """Advance every game by one joint action.

    Args:
        state: B games.
        actions: (B, 2) integer actions of player 0 and player 1 (`Action`).

    Returns:
        (new state, reward (B,) float32 shared by both players, shaped reward (B, 2) float32,
        done (B,) bool).
    """
    n = state.n_games
    a = check_actions(actions, n)
    lib = native.load(_C_SOURCE)
    if lib is not None:
        return _c_step(lib, state, a)
    r = rules(state.layout)
    pos, facing = state.pos, state.facing

    # Movement: blocked steps and collisions leave players where they were.
    ahead = pos + r.move_delta[a]
    ahead = np.where(r.blocked[ahead], pos, ahead)
    stuck = (ahead[:, 0] == ahead[:, 1]) | ((ahead[:, 0] == pos[:, 1]) & (ahead[:, 1] == pos[:, 0]))
    new_pos = np.where(stuck[:, None], pos, ahead)
    new_facing = np.where(a < 4, a, facing)

    # Interactions, player 0 first, on the cells faced before this step.
    cells = state.cells.copy()
    flat_cells = cells.reshape(-1)
    held = state.held.copy()
    reward = np.zeros(n, np.float32)
    shaped = np.zeros((n, 2), np.float32)
    n_cells = cells.shape[1]
    for player in (0, 1):
        games = np.flatnonzero(a[:, player] == Action.INTERACT)
        if games.size == 0:
            continue
        where = games * n_cells + pos[games, player] + r.facing_delta[facing[games, player]]
        key = held[games, player] * N_CELL_CODES + flat_cells[where]
        bonus = _SHAPED[key]
        takes = _TAKES_PLATE[key]
        if takes.any():
            bonus[takes] += PLATE_PICKUP_REWARD * _plate_pickup_useful(
                cells[games[takes]], held[games[takes]], r.pot_cells
            )
        flat_cells[where] = _NEW_CELL[key]
        held[games, player] = _NEW_HELD[key]
        reward[games] += _REWARD[key]
        shaped[games, player] = bonus

    # Cooking: every pot with status in 1..20 counts down.
    cells[:, r.pot_cells] = _COOK[cells[:, r.pot_cells]]

    time = state.time + 1
    new_state = State(state.layout, new_pos, new_facing, held, cells, time)
    return new_state, reward, shaped, time >= HORIZON


_C_SOURCE = Path(__file__).with_name("engine.c")


def implementation() -> str:
    """'c' where `step` runs engine.c, else 'numpy' and why."""
    return native.status(_C_SOURCE, "numpy")


class _CRules(ctypes.Structure):
    """engine.c's Rules."""

    _fields_ = [
        *((name, c_int) for name in ("n_cells", "n_pots", "n_cell_codes", "horizon")),
        *(
            (name, c_void_p)
            for name in (
                "blocked",
                "move_delta",
                "facing_delta",
                "pot_cells",
                "new_held",
                "new_cell",
                "takes_plate",
                "reward",
                "shaped",
                "cook",
            )
        ),  # fmt: skip
        ("plate_pickup_reward", c_float),
        *((name, c_int) for name in ("counter_plate", "pot_empty", "plate", "interact", "n_moves")),
    ]


@functools.cache
def _c_rules(layout: Layout) -> tuple[_CRules, tuple]:
    """engine.c's rules for a layout, and the arrays they point into (to keep them alive)."""
    r = rules(layout)
    arrays = tuple(
        np.ascontiguousarray(x, dtype)
        for x, dtype in (
            (r.blocked, np.uint8), (r.move_delta, np.int64), (r.facing_delta, np.int64),
            (r.pot_cells, np.int64), (_NEW_HELD, np.int64), (_NEW_CELL, np.uint8),
            (_TAKES_PLATE, np.uint8), (_REWARD, np.float32), (_SHAPED, np.float32),
            (_COOK, np.uint8),
        )
    )  # fmt: skip
    c_rules = _CRules(
        layout.n_cells, len(r.pot_cells), N_CELL_CODES, HORIZON,
        *(x.ctypes.data for x in arrays),
        PLATE_PICKUP_REWARD, CellCode.COUNTER_PLATE, CellCode.POT + POT_EMPTY, Item.PLATE,
        Action.INTERACT, len(Direction),
    )  # fmt: skip
    return c_rules, arrays


def _c_step(lib, state: State, a: np.ndarray) -> tuple[State, np.ndarray, np.ndarray, np.ndarray]:
    n = state.n_games
    c_rules, _ = _c_rules(state.layout)
    inputs = [
        np.ascontiguousarray(x, dtype)
        for x, dtype in (
            (state.pos, np.int64), (state.facing, np.int64), (state.held, np.int64),
            (state.cells, np.uint8), (state.time, np.int64), (a, np.int64),
        )
    ]  # fmt: skip
    pos, facing, held = (np.empty((n, 2), np.int64) for _ in range(3))
    cells = np.empty_like(inputs[3])
    time = np.empty(n, np.int64)
    reward, shaped, done = np.empty(n, np.float32), np.empty((n, 2), np.float32), np.empty(n, bool)
    outputs = (pos, facing, held, cells, time, reward, shaped, done)
    lib.step(ctypes.byref(c_rules), c_long(n), *map(native.pointer, (*inputs, *outputs)))
    return State(state.layout, pos, facing, held, cells, time), reward, shaped, done


def c_step(layout: Layout) -> tuple[int, ctypes.Structure] | None:
    """engine.c's `step` for other C code to call: its address and the layout's rules (pass
    a pointer to them as its first argument; keep the struct alive), or None where the C path
    cannot be built."""
    lib = native.load(_C_SOURCE)
    if lib is None:
        return None
    return ctypes.cast(lib.step, ctypes.c_void_p).value, _c_rules(layout)[0]


def _plate_pickup_useful(cells: np.ndarray, held: np.ndarray, pot_cells: np.ndarray) -> np.ndarray:
    """JaxMARL's condition for the plate-pickup bonus, on the map before the pickup:
    no plate on any counter, and fewer plates in hands than non-empty pots."""
    no_counter_plate = ~(cells == CellCode.COUNTER_PLATE).any(axis=1)
    busy_pots = (cells[:, pot_cells] != CellCode.POT + POT_EMPTY).sum(axis=1)
    plates_held = (held == Item.PLATE).sum(axis=1)
    return no_counter_plate & (plates_held < busy_pots)


def concat(states: list[State]) -> State:
    """One State holding the games of several States of the same layout, in order."""
    layout = states[0].layout
    if any(s.layout != layout for s in states):
        raise ValueError("can only concatenate states of the same layout")
    return State(
        layout,
        *(
            np.concatenate([getattr(s, f) for s in states])
            for f in ("pos", "facing", "held", "cells", "time")
        ),
    )
