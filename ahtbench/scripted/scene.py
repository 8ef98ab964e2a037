"""What one seat's observation says, decoded for the scripted chef (`decode` -> `Scene`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ahtbench.overcooked.engine import ONIONS_PER_SOUP, Item
from ahtbench.overcooked.layouts import Layout
from ahtbench.overcooked.observe import N_CHANNELS
from ahtbench.scripted.tables import chef_tables

# Observation channels the chef reads (see `ahtbench.overcooked.observe`).
_SELF, _OTHER, _SELF_FACING, _OTHER_FACING = 0, 1, 2, 6
_EMPTY_COUNTER, _POT_ONIONS, _COOK_TIME, _SOUP, _PLATE, _ONION = 11, 16, 20, 21, 22, 23
# Plain ints: IntEnum attribute lookups cost microseconds each, and act runs every step.
_NOTHING, _ONION_ITEM, _PLATE_ITEM, _SOUP_ITEM = (int(i) for i in Item)


@dataclass(frozen=True)
class Scene:
    """What one seat's observation says, decoded. B games, N = H * W cells, P pots.

    Attributes:
        pos, partner_pos: (B,) int64 flat cell of the observing player and of its partner.
        facing: (B,) int64 `Direction` of the observing player.
        held, partner_held: (B,) int64 `Item` in each player's hands.
        pot_onions: (B, P) int64 onions in each pot that has not started cooking (0..3).
        pot_time: (B, P) int64 cooking time left (1..19) of cooking pots, 0 otherwise.
        pot_ready: (B, P) bool pots holding a finished soup.
        counter_item: (B, N) int64 `Item` lying on each counter cell (NOTHING elsewhere).
        empty_counter: (B, N) bool counters with nothing on them.
    """

    pos: np.ndarray
    facing: np.ndarray
    held: np.ndarray
    partner_pos: np.ndarray
    partner_held: np.ndarray
    pot_onions: np.ndarray
    pot_time: np.ndarray
    pot_ready: np.ndarray
    counter_item: np.ndarray
    empty_counter: np.ndarray

    @property
    def pot_cooking(self) -> np.ndarray:
        """(B, P) bool: pots that are cooking or full (will be ready without more onions)."""
        return (self.pot_time > 0) | (self.pot_onions >= ONIONS_PER_SOUP)


def _held_item(cell_channels: np.ndarray) -> np.ndarray:
    """(B, 26) channels of a player's cell -> (B,) int64 `Item` it holds."""
    return (
        cell_channels[:, _ONION] * _ONION_ITEM
        + cell_channels[:, _PLATE] * _PLATE_ITEM
        + cell_channels[:, _SOUP] * _SOUP_ITEM
    ).astype(np.int64)


def decode(obs: np.ndarray, layout: Layout) -> Scene:
    """Read positions, facing, held items, pots and counter items from one seat's observation.

    Args:
        obs: (B, H, W, 26) uint8 observations of one seat (own layers first).
        layout: the kitchen (static tiles only; everything that changes comes from `obs`).

    Returns:
        The decoded `Scene`.
    """
    t = chef_tables(layout)
    n = obs.shape[0]
    o = obs.reshape(n, layout.n_cells, N_CHANNELS)
    games = np.arange(n)
    pos = o[:, :, _SELF].argmax(axis=1)
    partner_pos = o[:, :, _OTHER].argmax(axis=1)
    mine, theirs = o[games, pos], o[games, partner_pos]
    pots = o[:, t.pots]
    item = (
        o[:, :, _ONION] * _ONION_ITEM + o[:, :, _PLATE] * _PLATE_ITEM + o[:, :, _SOUP] * _SOUP_ITEM
    )
    return Scene(
        pos=pos,
        facing=mine[:, _SELF_FACING : _SELF_FACING + 4].argmax(axis=1),
        held=_held_item(mine),
        partner_pos=partner_pos,
        partner_held=_held_item(theirs),
        pot_onions=pots[:, :, _POT_ONIONS].astype(np.int64),
        pot_time=pots[:, :, _COOK_TIME].astype(np.int64),
        pot_ready=pots[:, :, _SOUP] > 0,
        counter_item=np.where(t.is_counter, item, 0).astype(np.int64),
        empty_counter=(o[:, :, _EMPTY_COUNTER] > 0) & t.is_counter,
    )
