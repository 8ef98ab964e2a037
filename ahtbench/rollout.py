"""Play two agents on B games in lock-step; every episode is exactly 400 steps."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ahtbench.agent import Agent
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import DELIVERY_REWARD, HORIZON, N_ACTIONS
from ahtbench.overcooked.layouts import Layout, get_layout
from ahtbench.overcooked.observe import observe


class InvalidActionError(ValueError):
    """An agent answered with something that is not one valid action per game."""


@dataclass(frozen=True)
class Episodes:
    """Per-game results of one batch of episodes.

    Attributes:
        returns: (B,) float64 sparse return (20 per delivered soup), shared by both players.
        shaped: (B, 2) float64 shaped return of seat 0 and seat 1.
    """

    returns: np.ndarray
    shaped: np.ndarray

    @property
    def soups(self) -> np.ndarray:
        return np.rint(self.returns / DELIVERY_REWARD).astype(np.int64)


def validate_actions(actions, n_games: int, who: str = "agent") -> np.ndarray:
    """Check an agent's answer: (B,) integers in [0, 6).

    Raises:
        InvalidActionError: saying what is wrong.
    """
    a = np.asarray(actions)
    if a.shape != (n_games,):
        raise InvalidActionError(
            f"{who} returned actions of shape {a.shape}; expected ({n_games},)"
        )
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)):
            raise InvalidActionError(f"{who} returned NaN or infinite actions")
        if not np.all(a == np.rint(a)):
            raise InvalidActionError(f"{who} returned non-integer actions")
    elif a.dtype.kind not in "iub":
        raise InvalidActionError(f"{who} returned actions of dtype {a.dtype}; expected integers")
    if a.size and (a.min() < 0 or a.max() >= N_ACTIONS):
        raise InvalidActionError(
            f"{who} returned an action outside [0, {N_ACTIONS}): {a[(a < 0) | (a >= N_ACTIONS)][0]}"
        )
    return a.astype(np.int64)


def play(
    layout: Layout | str,
    seat0: Agent,
    seat1: Agent,
    n_games: int,
    seed: int,
    on_step: Callable[[engine.State, np.ndarray], None] | None = None,
) -> Episodes:
    """Play n_games full episodes with `seat0` as player 0 and `seat1` as player 1.

    The game seed is `seed`; the agents are reset with seeds derived from it, so one call is
    reproducible as a whole. `on_step(state, returns)` is called after reset and after every
    step with the (B,) running sparse returns.
    """
    layout = get_layout(layout)
    state = engine.reset(layout, n_games, seed)
    seeds = np.random.SeedSequence(seed).generate_state(2)
    seat0.reset(n_games, int(seeds[0]))
    seat1.reset(n_games, int(seeds[1]))
    obs = observe(state)
    returns = np.zeros(n_games)
    shaped_returns = np.zeros((n_games, 2))
    if on_step:
        on_step(state, returns)
    for _ in range(HORIZON):
        joint = np.stack(
            [
                validate_actions(seat0.act(obs[0]), n_games, "seat 0"),
                validate_actions(seat1.act(obs[1]), n_games, "seat 1"),
            ],
            axis=1,
        )
        state, reward, shaped, _ = engine.step(state, joint)
        returns += reward
        shaped_returns += shaped
        observe(state, out=obs)
        if on_step:
            on_step(state, returns)
    return Episodes(returns=returns, shaped=shaped_returns)
