"""B games of one layout stepped together: the interface trainers and the evaluator use.

All games start together and, since every episode lasts exactly 400 steps, end together; the
step that ends them also starts the next episodes (as JaxMARL's auto-reset does), so the
observations it returns are those of the new episodes.
"""

from __future__ import annotations

import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import Layout, get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.overcooked.spaces import action_space, observation_space


class VectorOvercooked:
    """Args:
    layout: a classic layout name, a grid file path or a `Layout`.
    n_games: B.
    seed: seeds the first episodes; later episodes draw their seeds from it.

    The observation array returned by `reset` and `step` is one buffer reused on every call:
    copy what you keep.
    """

    def __init__(self, layout: Layout | str, n_games: int, seed: int = 0) -> None:
        self.layout = get_layout(layout)
        self.n_games = int(n_games)
        self.single_observation_space = observation_space(self.layout)
        self.single_action_space = action_space()
        self._seeds = np.random.SeedSequence(seed)
        self._obs = np.empty((2, self.n_games, *self.single_observation_space.shape), np.uint8)
        self.state = self._new_state()

    def _new_state(self) -> engine.State:
        seed = int(self._seeds.spawn(1)[0].generate_state(1)[0])
        return engine.reset(self.layout, self.n_games, seed)

    def reset(self) -> np.ndarray:
        """Start new episodes. Returns (2, B, H, W, 26) uint8 observations (seat first)."""
        self.state = self._new_state()
        return observe(self.state, out=self._obs)

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Args:
            actions: (B, 2) ints, player 0's and player 1's action in each game.

        Returns:
            obs (2, B, H, W, 26) uint8, reward (B,) float32, shaped reward (B, 2) float32,
            done (B,) bool.
        """
        self.state, reward, shaped, done = engine.step(self.state, actions)
        if done.all():
            self.state = self._new_state()
        return observe(self.state, out=self._obs), reward, shaped, done
