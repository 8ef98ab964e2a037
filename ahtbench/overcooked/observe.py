"""The 26-channel lossless observation, identical to JaxMARL 0.2.0's `Overcooked.get_obs`.

An observation is (H, W, 26) uint8 per game and seat; the observing player's layers come first.

Channels (all 0/1 unless stated):
    0   position of the observing player
    1   position of the other player
    2-5 the observing player's facing (up, down, right, left): a 1 at its cell in one layer
    6-9 the other player's facing, likewise
    10  pots
    11  empty counters (JaxMARL's "wall" layer: a counter carrying an item is not marked)
    12  onion piles
    13  tomato piles (always 0)
    14  plate piles
    15  serving spots
    16  onions in a pot that has not started cooking (0-3)
    17  tomatoes in pot (always 0)
    18  onions in soup (3): cooking or ready pots, soups on counters, soups in hands
    19  tomatoes in soup (always 0)
    20  cooking time left (19..1) of cooking pots
    21  soup ready: ready pots, soups on counters, soups in hands
    22  plates on counters or in hands
    23  onions on counters or in hands
    24  tomatoes (always 0)
    25  urgency: the whole layer is 1 once fewer than 40 steps are left

Every cell is encoded independently of the others given its content, so the encoding is one
table lookup per cell: the state's cell code, or for the two player cells a code for
(which player, facing, held item), offset by the urgency flag.
"""

from __future__ import annotations

import ctypes
import functools
from ctypes import c_long
from pathlib import Path

import numpy as np

from ahtbench import native
from ahtbench.overcooked.engine import (
    HORIZON,
    N_CELL_CODES,
    ONIONS_PER_SOUP,
    POT_EMPTY,
    POT_FULL,
    POT_READY,
    CellCode,
    Item,
    State,
)

_C_SOURCE = Path(__file__).with_name("observe.c")
N_CHANNELS = 26
URGENCY_STEPS = 40

# Codes for cells that hold a player: PLAYER + (other * 4 + facing) * 4 + held item.
_PLAYER = N_CELL_CODES
_N_CODES = N_CELL_CODES + 2 * 4 * len(Item)


def _item_layers(row: np.ndarray, item: int) -> None:
    if item == Item.ONION:
        row[23] = 1
    elif item == Item.PLATE:
        row[22] = 1
    elif item == Item.SOUP:
        row[18] = ONIONS_PER_SOUP
        row[21] = 1


@functools.cache
def _encoding_table() -> np.ndarray:
    """(2 * n_codes, 26) uint8: the channels of a cell for each code, without and with urgency."""
    table = np.zeros((2, _N_CODES, N_CHANNELS), np.uint8)
    t = table[0]
    t[CellCode.COUNTER, 11] = 1
    for item in (Item.ONION, Item.PLATE, Item.SOUP):
        _item_layers(t[CellCode.COUNTER + item], item)
    t[CellCode.ONION_PILE, 12] = 1
    t[CellCode.PLATE_PILE, 14] = 1
    t[CellCode.SERVING, 15] = 1
    for status in range(POT_EMPTY + 1):
        row = t[CellCode.POT + status]
        row[10] = 1
        if status >= POT_FULL:
            row[16] = POT_EMPTY - status
        else:
            row[18] = ONIONS_PER_SOUP
            row[20] = status
            row[21] = status == POT_READY
    for other in (0, 1):
        for facing in range(4):
            for item in Item:
                row = t[_PLAYER + (other * 4 + facing) * len(Item) + item]
                row[other] = 1
                row[2 + 4 * other + facing] = 1
                _item_layers(row, item)
    table[1] = table[0]
    table[1, :, 25] = 1
    table.setflags(write=False)
    return table.reshape(2 * _N_CODES, N_CHANNELS)


def encoding_table() -> np.ndarray:
    """(N_CODES, 26) uint8: row c is the 26 channels of a cell whose code is c (read-only)."""
    return _encoding_table()


N_CODES = 2 * _N_CODES


def c_cell_codes() -> tuple[int, tuple[int, ...]] | None:
    """observe.c's `cell_codes` for other C code to call: its address and the arguments it takes
    after the state (horizon, urgency steps, urgency offset, player code, items, other player's
    offset), or None where the C path cannot be built."""
    lib = native.load(_C_SOURCE)
    if lib is None:
        return None
    address = ctypes.cast(lib.cell_codes, ctypes.c_void_p).value
    return address, (HORIZON, URGENCY_STEPS, _N_CODES, _PLAYER, len(Item), 4 * len(Item))


def cell_codes(state: State) -> np.ndarray:
    """Per-seat cell codes, from which observations are one table lookup:
    ``observe(state)[seat, b].reshape(H * W, 26) == encoding_table()[cell_codes(state)[seat, b]]``.

    Returns:
        (2, B, H * W) int64 codes in [0, N_CODES).
    """
    n, n_cells = state.cells.shape
    lib = native.load(_C_SOURCE)
    if lib is not None:  # observe.c: the same, without numpy's cost per operation
        codes = np.empty((2, n, n_cells), np.int64)
        inputs = [
            np.ascontiguousarray(x, dtype)
            for x, dtype in (
                (state.pos, np.int64), (state.facing, np.int64), (state.held, np.int64),
                (state.cells, np.uint8), (state.time, np.int64),
            )
        ]  # fmt: skip
        lib.cell_codes(
            c_long(n), n_cells, *map(native.pointer, inputs), HORIZON, URGENCY_STEPS, _N_CODES,
            _PLAYER, len(Item), 4 * len(Item), native.pointer(codes),
        )  # fmt: skip
        return codes
    urgent = (HORIZON - state.time) < URGENCY_STEPS
    codes = np.empty((2, n, n_cells), np.int64)
    codes[0] = state.cells
    player_code = _PLAYER + state.facing * len(Item) + state.held
    if urgent.any():
        codes[0, urgent] += _N_CODES
        player_code[urgent] += _N_CODES
    codes[1] = codes[0]
    player_cells = state.pos + (np.arange(n) * n_cells)[:, None]
    for seat in (0, 1):
        flat = codes[seat].reshape(-1)
        flat[player_cells[:, seat]] = player_code[:, seat]
        flat[player_cells[:, 1 - seat]] = player_code[:, 1 - seat] + 4 * len(Item)
    return codes


def expand_rows(codes: np.ndarray, rows: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Observations of chosen rows of codes: ``out[i] = encoding_table()[codes[rows[i]]]``.

    Args:
        codes: (R, H * W) int64 cell codes (C-contiguous), e.g. `cell_codes` of both seats
            reshaped to (2 * B, H * W).
        rows: (...) int64 indices into codes' first axis.
        out: (*rows.shape, H, W, 26) uint8 C-contiguous buffer, written and returned.
    """
    table = _encoding_table()
    n_cells = codes.shape[-1]
    if out.dtype != np.uint8 or out.size != rows.size * n_cells * N_CHANNELS:
        raise ValueError(f"out must be uint8 with {rows.size * n_cells * N_CHANNELS} values")
    if rows.size and (rows.min() < 0 or rows.max() >= len(codes)):
        raise IndexError(f"rows must lie in [0, {len(codes)})")
    lib = native.load(_C_SOURCE)
    if lib is None or not (codes.flags.c_contiguous and out.flags.c_contiguous):
        looked_up = np.take(table, codes[rows], axis=0, mode="clip")
        np.copyto(out, looked_up.reshape(out.shape))
        return out
    rows = np.ascontiguousarray(rows, np.int64)
    lib.expand_rows(
        c_long(rows.size), n_cells, native.pointer(rows), native.pointer(codes),
        native.pointer(table), len(table), N_CHANNELS, native.pointer(out),
    )  # fmt: skip
    return out


def observe(state: State, out: np.ndarray | None = None) -> np.ndarray:
    """Observations of both seats.

    Args:
        state: B games.
        out: optional (2, B, H, W, 26) uint8 buffer to write into. Reusing one buffer across steps
            is markedly faster (a fresh megabyte-sized array page-faults on first write).

    Returns:
        (2, B, H, W, 26) uint8; index 0 is player 0's view, index 1 player 1's.
    """
    n, n_cells = state.cells.shape
    layout = state.layout
    shape = (2, n, layout.height, layout.width, N_CHANNELS)
    if out is None:
        out = np.empty(shape, np.uint8)
    elif out.shape != shape or out.dtype != np.uint8:
        raise ValueError(f"out must be a uint8 array of shape {shape}; got {out.dtype} {out.shape}")
    # mode="clip" (the codes are always in range) writes into `out` directly; the default
    # mode="raise" goes through a temporary copy of it, which made this 4x slower.
    np.take(
        _encoding_table(),
        cell_codes(state),
        axis=0,
        out=out.reshape(2, n, n_cells, N_CHANNELS),
        mode="clip",
    )
    return out


def observation_shape(layout) -> tuple[int, int, int]:
    """(H, W, 26): the shape of one seat's observation of one game."""
    return (layout.height, layout.width, N_CHANNELS)
