"""The `Agent` protocol that every player follows: submissions, partners and reference entries.

An agent plays one seat of B games at once. It sees only its own seat's observation, the
26-channel encoding documented in `ahtbench.overcooked.observe` (own layers first), and answers
with one action per game (0 up, 1 down, 2 right, 3 left, 4 stay, 5 interact).

The observation array passed to `act` is only valid during the call (the engine reuses its
buffer): copy whatever you keep, e.g. ``np.array(obs)``.

An agent of ours may also act from the cell codes an observation is made of (`act_codes`,
where `reads_codes` says so): the evaluator then skips making its observations.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ahtbench.overcooked.engine import N_ACTIONS, Action


@runtime_checkable
class Agent(Protocol):
    def reset(self, n_games: int, seed: int) -> None:
        """New episodes begin in all n_games games; seed makes any randomness reproducible."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(B, H, W, 26) uint8 observations -> (B,) int actions in [0, 6)."""


def reads_codes(agent) -> bool:
    """Whether `agent` acts from cell codes too: ``act_codes(codes)`` with (B, H * W) int64
    codes (`ahtbench.overcooked.observe.cell_codes` of its seat) decides as ``act`` does on
    ``encoding_table()[codes]``, the observation they make."""
    return bool(getattr(agent, "reads_codes", False))


class RandomAgent:
    """Uniformly random actions: the lower floor of any ranking."""

    def __init__(self, layout: str | None = None) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, n_games: int, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._rng.integers(0, N_ACTIONS, size=obs.shape[0])


class IdleAgent:
    """Always stays: a partner that leaves all the work to the other player."""

    def __init__(self, layout: str | None = None) -> None:
        pass

    def reset(self, n_games: int, seed: int) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.full(obs.shape[0], Action.STAY, np.int64)
