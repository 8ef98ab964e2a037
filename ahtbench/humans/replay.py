"""The replay check of the human data (`ahtbench data check`): step every recorded state with its
recorded joint action through the engine and compare with the recorded next state."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ahtbench.humans.data import LAYOUT_NAMES, SPLITS, HumanGames, load
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import State

MISMATCH_KINDS = ("position", "orientation", "held", "pot", "counter", "reward")


@dataclass(frozen=True)
class ReplayResult:
    """How well `engine.step` reproduces one layout's recorded transitions.

    Attributes:
        layout, split: which games.
        n_transitions: transitions replayed.
        n_exact: transitions whose stepped state equals the recorded next state in positions,
            orientations, held items and every cell (pots and counters), with the same reward.
        kinds: transitions that differ, by what differs (one transition may count in several):
            position / orientation / held / pot / counter / reward.
        lagged: differing transitions whose recorded next state equals the state before, i.e.
            the recorded action had no recorded effect (a data-collection lag, not dynamics).
        cook_clipped: transitions from a state with a soup cooked past 20 steps; the conversion
            clips these to ready, so they agree by construction of the mapping, not by luck.
    """

    layout: str
    split: str
    n_transitions: int
    n_exact: int
    kinds: dict[str, int]
    lagged: int
    cook_clipped: int

    @property
    def agreement(self) -> float:
        return self.n_exact / self.n_transitions if self.n_transitions else float("nan")


def _differs(a: State, b: State, cells: np.ndarray | None = None) -> dict[str, np.ndarray]:
    n = a.n_games
    out = {
        "position": (a.pos != b.pos).any(1),
        "orientation": (a.facing != b.facing).any(1),
        "held": (a.held != b.held).any(1),
    }
    cell_diff = a.cells != b.cells
    pots = engine.rules(a.layout).pot_cells
    is_pot = np.zeros(a.layout.n_cells, bool)
    is_pot[pots] = True
    out["pot"] = cell_diff[:, is_pot].any(1) if is_pot.any() else np.zeros(n, bool)
    out["counter"] = cell_diff[:, ~is_pot].any(1)
    return out


def replay(games: HumanGames) -> ReplayResult:
    """Step every recorded state with its recorded joint action and compare with the recording."""
    stepped, reward, _, _ = engine.step(games.states, games.actions)
    kinds = _differs(stepped, games.next_states)
    kinds["reward"] = reward != games.reward
    bad = np.any(list(kinds.values()), axis=0)
    unchanged = ~np.any(list(_differs(games.states, games.next_states).values()), axis=0)
    return ReplayResult(
        layout=games.layout.name,
        split=games.split,
        n_transitions=games.n_transitions,
        n_exact=int((~bad).sum()),
        kinds={k: int(kinds[k].sum()) for k in MISMATCH_KINDS},
        lagged=int((bad & unchanged).sum()),
        cook_clipped=int(games.cook_clipped.sum()),
    )


def replay_all() -> list[ReplayResult]:
    """`replay` of every layout of both splits (needs the fetched data)."""
    return [replay(load(name, split)) for split in SPLITS for name in LAYOUT_NAMES.values()]
