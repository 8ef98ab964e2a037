"""Gymnasium spaces of one seat: what `observe` builds for one game, and the six actions."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from ahtbench.overcooked.engine import N_ACTIONS
from ahtbench.overcooked.layouts import Layout
from ahtbench.overcooked.observe import observation_shape


def observation_space(layout: Layout) -> spaces.Box:
    """(H, W, 26) uint8: the array `observe` returns per game and seat (JaxMARL declares (W, H, 26)
    but builds (H, W, 26); we declare what we build)."""
    return spaces.Box(low=0, high=255, shape=observation_shape(layout), dtype=np.uint8)


def action_space() -> spaces.Discrete:
    return spaces.Discrete(N_ACTIONS)
