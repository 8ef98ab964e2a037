"""The smallest submission: uniformly random actions.

Evaluate it with:  ahtbench evaluate agents/examples/random_agent.py
"""

import numpy as np


class RandomAgent:
    """Plays one seat of B games at once; ahtbench builds one per layout."""

    def __init__(self, layout: str) -> None:
        self.layout = layout  # e.g. "cramped_room"; unused here
        self.rng = np.random.default_rng(0)

    def reset(self, n_games: int, seed: int) -> None:
        # New episodes start in all n_games games. Draw all randomness from `seed`, so the same
        # evaluation seed gives the same numbers.
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        # obs: (n_games, H, W, 26) uint8, this seat's view (own player in channels 0, 2-5).
        # Return one action per game: 0 up, 1 down, 2 right, 3 left, 4 stay, 5 interact.
        return self.rng.integers(0, 6, size=len(obs))


def make_agent(layout: str) -> RandomAgent:
    return RandomAgent(layout)
