"""The floor reference's agent: it always stays, so a partner's return with it is what the
partner achieves alone (`R_floor`).

Stored floor runs are only used while this file is unchanged (its sha256 is the reference's
fingerprint), so keep the file as it is.
"""

from __future__ import annotations

import numpy as np

from ahtbench.overcooked.engine import Action


class AlwaysStay:
    """Stays in every game at every step."""

    def __init__(self, layout: str | None = None) -> None:
        pass

    def reset(self, n_games: int, seed: int) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.full(obs.shape[0], Action.STAY, np.int64)
