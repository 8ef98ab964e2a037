"""The ctypes side of chef.c: the scripted chef's step in C, built at first use by `native`.

`NativeStep` holds the C views of one chef's tables, config and state; `ScriptedChef` uses it
where the library builds and runs its numpy code otherwise (both decide identically).
"""

from __future__ import annotations

import ctypes
from ctypes import c_long, c_void_p
from pathlib import Path

import numpy as np

from ahtbench import native
from ahtbench.overcooked.observe import encoding_table

C_SOURCE = Path(__file__).with_name("chef.c")

_TABLE_ARRAYS = (
    ("kind", np.int64),
    ("pot_index", np.int64),
    ("pots", np.int64),
    ("steps", np.int64),
    ("free_steps", np.int64),
    ("free_first", np.int64),
    ("facing_delta", np.int64),
    ("first", np.int8),
    ("near", np.uint8),
    ("is_floor", np.uint8),
    ("is_counter", np.uint8),
    ("reach_pot", np.uint8),
    ("reach_serving", np.uint8),
)
_CONFIG_FIELDS = (
    "preference",
    "horizon",
    "anticipate",
    "patience",
    "latency",
    "unreachable",
    "through_partner",
    "no_task",
    "active_window",
    "carry_window",
    "give_way_steps",
    "detour_steps",
    "plate_lead",
)
# The chef's state between steps, as ScriptedChef's attributes (all int64 but spots).
STATE_FIELDS = (
    "last_pos",
    "last_dest",
    "blocked",
    "detour",
    "held_up_for",
    "pressed",
    "press_left",
    "partner_seen_pos",
    "partner_seen_held",
    "partner_still",
    "partner_holding",
    "held",
    "history",
    "spots",
)
_PLAN_INTS = ("action", "target", "seen_pos", "scene_pos", "partner_pos", "seen_held")
_PLAN_FLAGS = ("idle", "sidestep", "blocked_now", "waiting")


class _Tables(ctypes.Structure):
    _fields_ = [("n_cells", c_long), ("n_pots", c_long)] + [
        (name, c_void_p)
        for name in (
            "kind",
            "pot_index",
            "pots",
            "steps",
            "free_steps",
            "free_first",
            "facing_delta",
            "first",
            "near",
            "is_floor",
            "is_counter",
            "reach_pot",
            "reach_serving",
        )
    ]


class _Config(ctypes.Structure):
    _fields_ = [(name, c_long) for name in _CONFIG_FIELDS]


class _State(ctypes.Structure):
    _fields_ = [(name, c_void_p) for name in STATE_FIELDS]


class _Plan(ctypes.Structure):
    _fields_ = [(name, c_void_p) for name in (*_PLAN_INTS, *_PLAN_FLAGS)]


def library() -> ctypes.CDLL | None:
    """chef.c's library, or None where it cannot be built."""
    lib = native.load(C_SOURCE)
    if lib is not None and not getattr(lib, "_chef_typed", False):
        lib.chef_step.restype = c_long
        lib.chef_step.argtypes = [c_void_p] * 4 + [c_long] + [c_void_p] * 8
        lib._chef_typed = True
    return lib


def implementation() -> str:
    """'c' where the chef runs chef.c, else 'numpy' and why."""
    return native.status(C_SOURCE, "numpy")


def _address(x: np.ndarray) -> int | None:
    return x.ctypes.data if x.nbytes else None


class NativeStep:
    """One chef's step in C: its tables and config bound once, its state bound at every reset.

    Args:
        lib: chef.c's library.
        tables: the chef's `ChefTables`.
        config: (name -> int) for every config field of chef.c (horizon -1: unlimited).
    """

    def __init__(self, lib: ctypes.CDLL, tables, config: dict[str, int]) -> None:
        self.lib = lib
        self._keep = {
            name: np.ascontiguousarray(getattr(tables, name), dtype)
            for name, dtype in _TABLE_ARRAYS
        }
        self.tables = _Tables(
            len(tables.kind),
            len(tables.pots),
            *(_address(self._keep[name]) for name, _ in _TABLE_ARRAYS),
        )
        self.config = _Config(*(int(config[name]) for name in _CONFIG_FIELDS))
        self.state = _State()
        self.plan = _Plan()
        # made once: building these argument objects every call costs more than the C step
        # of a small batch
        self._args = tuple(map(ctypes.byref, (self.tables, self.config, self.state, self.plan)))

    def bind(self, chef_state: dict[str, np.ndarray], rng: np.random.Generator) -> None:
        """Point the C state at the chef's arrays (updated in place from then on) and at the
        bit generator of `rng`, which the step draws from, and make the per-step buffers for
        their batch size."""
        for name in STATE_FIELDS:
            setattr(self.state, name, _address(chef_state[name]))
        self._state_arrays = chef_state
        self._rng = rng  # the C side holds its bit generator's address
        n = len(chef_state["last_pos"])
        self._ints = {name: np.empty(n, np.int64) for name in _PLAN_INTS}
        self._flags = {name: np.empty(n, np.uint8) for name in _PLAN_FLAGS}
        for name, x in (self._ints | self._flags).items():
            setattr(self.plan, name, _address(x))
        self.n_games = n
        # The step's buffers (random moves and coins, actions, picked), their addresses made once.
        self._move, self._u = np.empty(n, np.int64), np.empty(n, np.float64)
        self._actions, self._picked = np.empty(n, np.int64), np.empty(n, np.uint8)
        self._buffers = [_address(x) for x in (self._move, self._u, self._actions, self._picked)]
        self._bitgen = rng.bit_generator.ctypes.bit_generator.value
        self._table = _address(np.ascontiguousarray(encoding_table()))

    def step(self, obs: np.ndarray | None = None, codes: np.ndarray | None = None) -> np.ndarray:
        """One step from (B, H, W, 26) uint8 C-contiguous observations, or from (B, H * W)
        int64 C-contiguous cell codes; returns the (B,) int64 actions (a new array)."""
        if codes is not None:
            view = (None, native.pointer(codes), self._table)
        else:
            view = (native.pointer(obs), None, None)
        if self.lib.chef_step(*self._args, self.n_games, *view, self._bitgen, *self._buffers):
            raise MemoryError("chef.c could not allocate its scratch space")
        return self._actions.copy()
