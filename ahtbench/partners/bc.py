"""The behaviour-cloned partners as players: the features a BC net reads, the net, and `BCAgent`
(sampling from the net with Carroll et al.'s anti-stuck rule), which the registry builds as
``bc-train/<layout>-v1`` and ``human-proxy/<layout>-v1``.

How the nets are trained, and why each choice was made, is `ahtbench.train.bc`.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ahtbench import native
from ahtbench.errors import UserError
from ahtbench.mlp_kernel import FrozenMLP
from ahtbench.overcooked.engine import DIRECTION_XY, N_ACTIONS
from ahtbench.overcooked.layouts import Layout, Tile, get_layout
from ahtbench.overcooked.observe import N_CHANNELS
from ahtbench.overcooked.paths import UNREACHABLE, path_tables
from ahtbench.partners.registry import REPO_ROOT

FEATURE_CHANNELS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 16, 18, 20, 21, 22, 23)
_SCALE = np.ones(N_CHANNELS, np.float32)
_SCALE[[16, 18]] = 1 / 3  # onions: 0..3
_SCALE[20] = 1 / 20  # cooking time left: 0..19
_SCALE = _SCALE[list(FEATURE_CHANNELS)]


@dataclass(frozen=True)
class PlayConfig:
    """How a trained net is played (recorded in the manifest, used by `BCAgent`)."""

    stochastic: bool = True
    """sample actions from the predicted distribution (else take the most likely)"""
    stuck_steps: int = 3
    """Carroll's anti-stuck rule after this many unchanged steps; 0 turns it off"""


# -- features and net ----------------------------------------------------------------------------


def grid_features(obs: np.ndarray, layout: Layout | None = None) -> np.ndarray:
    """(B, H, W, 26) uint8 observations -> (B, H * W * 17) float32 features."""
    x = obs[..., list(FEATURE_CHANNELS)].astype(np.float32) * _SCALE
    return x.reshape(obs.shape[0], -1)


# Observation channels the hand-made features read (see `ahtbench.overcooked.observe`).
_POS, _OTHER_POS, _FACING, _OTHER_FACING = 0, 1, 2, 6
_POT_ONIONS, _COOK_TIME, _READY, _PLATE, _ONION = 16, 20, 21, 22, 23
_FAR = 10.0  # distance scale of the "steps to" features


@functools.cache
def _layout_tables(layout: Layout):
    """Per-layout constants of the hand-made features, cached."""
    w = layout.width
    tiles = layout.tiles
    xy = np.stack([np.arange(layout.n_cells) % w, np.arange(layout.n_cells) // w], 1)
    steps = path_tables(layout).steps.astype(np.float32)  # (target, from)
    blocked = tiles != Tile.FLOOR
    neighbours = np.array(
        [
            [
                c + dy * w + dx if 0 <= c % w + dx < w and 0 <= c // w + dy < layout.height else c
                for dx, dy in DIRECTION_XY
            ]
            for c in range(layout.n_cells)
        ]
    )
    return xy, steps, blocked[neighbours], {t: tiles == t for t in Tile}, layout.cells_of(Tile.POT)


_C_SOURCE = Path(__file__).with_name("bc.c")
_C_MAX_CELLS = 4096  # bc.c's MAX_CELLS
_C_MAX_ACTIONS = 64  # bc.c's bc_choose


@functools.cache
def _c_tables(layout: Layout) -> tuple[np.ndarray, ...]:
    """`_layout_tables` as bc.c's `hand_features` reads them."""
    xy, steps, wall, _, pots = _layout_tables(layout)
    return (
        np.ascontiguousarray(steps, np.float32),
        np.ascontiguousarray(xy, np.int64),
        np.ascontiguousarray(wall, np.uint8),
        np.ascontiguousarray(layout.tiles, np.uint8),
        np.ascontiguousarray(pots, np.int64),
    )


def hand_features(obs: np.ndarray, layout: Layout) -> np.ndarray:
    """`hand_features_numpy` in C (bc.c), value for value; numpy where bc.c cannot be built.

    Args:
        obs: (B, H, W, 26) uint8 observations of one seat.
        layout: the kitchen they come from.

    Returns:
        (B, F) float32.
    """
    lib = native.load(_C_SOURCE)
    if lib is None or layout.n_cells > _C_MAX_CELLS:
        return hand_features_numpy(obs, layout)
    steps, xy, wall, tiles, pots = _c_tables(layout)
    n = obs.shape[0]
    out = np.empty((n, 2 * (4 + 3 + 3 * 7 + 4) + 6 * len(pots) + 4), np.float32)
    obs = np.ascontiguousarray(obs, np.uint8)
    lib.hand_features(
        ctypes.c_int(n),
        ctypes.c_int(layout.n_cells),
        *map(native.pointer, (obs, steps, xy, wall, tiles)),
        ctypes.c_int(len(pots)),
        native.pointer(pots),
        ctypes.c_float(UNREACHABLE),
        native.pointer(out),
    )
    return out


def hand_features_numpy(obs: np.ndarray, layout: Layout) -> np.ndarray:
    """Carroll et al.-style features of the acting player, computed from the observation alone.

    For each player (own first): facing (4) and held item (onion, plate, soup) one-hots; for
    each of seven targets (onion source, plate source, soup to take (counter soup or ready pot),
    serving spot, empty counter, pot that takes an onion, cooking or ready pot) the offset
    (dx, dy) to the nearest one by walking distance and that distance / 10 (zeros and 1 if
    there is none); which of the four neighbouring cells are blocked. Then, for every pot in
    grid order: onions / 3, cooking, ready, cook time left / 20 and its offset from the own
    player; the other player's offset; the own (x, y).

    Args:
        obs: (B, H, W, 26) uint8 observations of one seat.
        layout: the kitchen they come from.

    Returns:
        (B, F) float32.
    """
    n = obs.shape[0]
    xy, steps, wall, is_tile, pots = _layout_tables(layout)
    o = obs.reshape(n, -1, N_CHANNELS).astype(np.float32)
    rows = np.arange(n)
    cells = [o[:, :, _POS].argmax(1), o[:, :, _OTHER_POS].argmax(1)]
    on_floor = is_tile[Tile.FLOOR][None, :]
    counter = is_tile[Tile.COUNTER][None, :]
    onion_src = is_tile[Tile.ONION_PILE][None, :] | (counter & (o[:, :, _ONION] > 0))
    plate_src = is_tile[Tile.PLATE_PILE][None, :] | (counter & (o[:, :, _PLATE] > 0))
    is_pot = is_tile[Tile.POT][None, :]
    soup_src = (counter | is_pot) & (o[:, :, _READY] > 0) & ~on_floor
    pot_open = (
        is_pot & (o[:, :, _COOK_TIME] == 0) & (o[:, :, _READY] == 0) & (o[:, :, _POT_ONIONS] < 3)
    )
    pot_busy = is_pot & ((o[:, :, _COOK_TIME] > 0) | (o[:, :, _READY] > 0))
    empty_counter = counter & (o[:, :, 11] > 0)
    serving = np.broadcast_to(is_tile[Tile.SERVING], onion_src.shape)
    targets = [onion_src, plate_src, soup_src, serving, empty_counter, pot_open, pot_busy]
    parts = []
    for who, cell in enumerate(cells):
        facing_ch = _FACING if who == 0 else _OTHER_FACING
        parts.append(o[rows, cell, facing_ch : facing_ch + 4] > 0)
        parts.append(
            np.stack([o[rows, cell, _ONION], o[rows, cell, _PLATE], o[rows, cell, _READY]], 1) > 0
        )
        dist_from = steps[:, cell].T  # (B, cells)
        for mask in targets:
            d = np.where(mask, dist_from, np.inf)
            best = d.argmin(1)
            found = np.isfinite(d[rows, best]) & (d[rows, best] < UNREACHABLE)
            off = (xy[best] - xy[cell]) * found[:, None]
            parts.append(off)
            parts.append(np.where(found, d[rows, best] / _FAR, 1.0)[:, None])
        parts.append(wall[cell])
    for pot in pots:
        parts.append(
            np.stack(
                [
                    o[:, pot, _POT_ONIONS] / 3,
                    o[:, pot, _COOK_TIME] > 0,
                    o[:, pot, _READY] > 0,
                    o[:, pot, _COOK_TIME] / 20,
                ],
                1,
            )
        )
        parts.append(xy[pot] - xy[cells[0]])
    parts.append(xy[cells[1]] - xy[cells[0]])
    parts.append(xy[cells[0]])
    return np.concatenate([np.asarray(p, np.float32).reshape(n, -1) for p in parts], 1)


FEATURES = {"hand": hand_features, "grid": grid_features}
FEATURES_NUMPY = {"hand": hand_features_numpy, "grid": grid_features}  # the reference of FEATURES


def features(obs: np.ndarray, layout: Layout, kind: str) -> np.ndarray:
    """(B, H, W, 26) uint8 observations of one seat -> (B, F) float32 features of `kind`."""
    return FEATURES[kind](obs, layout)


def make_net(n_features: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = n_features
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, N_ACTIONS))
    return nn.Sequential(*layers)


# -- playing -------------------------------------------------------------------------------------


def load_net(checkpoint: str | Path, manifest: dict | None = None) -> tuple[nn.Sequential, dict]:
    """The net of a checkpoint, checked against the sha256 in its manifest.

    Raises:
        UserError: missing files or a checksum mismatch.
    """
    checkpoint = Path(checkpoint)
    if not checkpoint.is_absolute() and not checkpoint.is_file():
        checkpoint = REPO_ROOT / checkpoint
    mpath = checkpoint.with_suffix(".json")
    if manifest is None:
        if not mpath.is_file():
            raise UserError(f"BC checkpoint {checkpoint} has no manifest {mpath.name} beside it")
        manifest = json.loads(mpath.read_text())
    if not checkpoint.is_file():
        raise UserError(
            f"BC checkpoint {checkpoint} does not exist; run "
            "`ahtbench train-partners bc` to rebuild it"
        )
    data = checkpoint.read_bytes()
    if hashlib.sha256(data).hexdigest() != manifest["file_sha256"]:
        raise UserError(
            f"BC checkpoint {checkpoint} does not match the sha256 in its manifest; "
            "run `ahtbench train-partners bc` to rebuild it"
        )
    state = torch.load(io.BytesIO(data), weights_only=True)
    net = make_net(manifest["n_features"], tuple(manifest["config"]["hidden"]))
    net.load_state_dict(state)
    net.eval()
    return net, manifest


class BCAgent:
    """A behaviour-cloned human (Agent protocol): samples from the net, with Carroll's anti-stuck.

    Args:
        checkpoint: path of a ``.pt`` file with its ``.json`` manifest beside it.
        layout: optional layout name; if given it must be the one the net was trained on.
        stochastic, stuck_steps: override the manifest's `PlayConfig`.
    """

    def __init__(
        self,
        checkpoint: str | Path,
        layout: str | None = None,
        stochastic: bool | None = None,
        stuck_steps: int | None = None,
    ) -> None:
        torch.set_num_threads(1)
        net, manifest = load_net(checkpoint)
        if layout is not None and get_layout(layout).name != manifest["layout"]:
            raise UserError(f"BC partner {manifest['id']} plays {manifest['layout']}, not {layout}")
        self._setup(net, manifest, stochastic, stuck_steps)

    @classmethod
    def from_net(
        cls,
        net: nn.Module,
        manifest: dict,
        stochastic: bool | None = None,
        stuck_steps: int | None = None,
    ) -> BCAgent:
        """An agent around a net in memory; `manifest` needs layout, config and play."""
        agent = cls.__new__(cls)
        agent._setup(net, manifest, stochastic, stuck_steps)
        return agent

    def _setup(self, net, manifest, stochastic, stuck_steps) -> None:
        self.net, self.manifest = net, manifest
        # the net is frozen from here on: played from a copy of its weights, torch's bits in C
        self._forward = FrozenMLP(net)
        play = self.manifest["play"]
        self.stochastic = play["stochastic"] if stochastic is None else stochastic
        self.stuck_steps = play["stuck_steps"] if stuck_steps is None else stuck_steps
        self.layout = get_layout(self.manifest["layout"])
        self.feature_kind = self.manifest["config"]["features"]
        self.reset(1, 0)

    def reset(self, n_games: int, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        k = max(self.stuck_steps, 1)
        # Last k (cell, facing) before acting and the actions taken; -1 = no history yet.
        self._where = np.full((n_games, k), -1, np.int64)
        self._acted = np.full((n_games, k), -1, np.int64)

    def probabilities(self, obs: np.ndarray) -> np.ndarray:
        """(B, H, W, 26) -> (B, 6) float64 action probabilities of the net (no anti-stuck)."""
        logits = self._forward(features(obs, self.layout, self.feature_kind))
        return torch.softmax(torch.from_numpy(logits).double(), dim=1).numpy()

    def act(self, obs: np.ndarray) -> np.ndarray:
        probs = self.probabilities(obs)
        n = obs.shape[0]
        if self._where.shape[0] != n:
            self.reset(n, int(self._rng.integers(2**31)))
        u = self._rng.random(n) if self.stochastic else None
        lib = native.load(_C_SOURCE)
        if lib is None or probs.shape[1] > _C_MAX_ACTIONS:
            return self._choose(obs, probs, u)
        action = np.empty(n, np.int64)
        obs = np.ascontiguousarray(obs, np.uint8)
        probs = np.ascontiguousarray(probs, np.float64)
        lib.bc_choose(
            ctypes.c_int(n),
            ctypes.c_int(probs.shape[1]),
            ctypes.c_int(self.layout.n_cells),
            native.pointer(obs),
            native.pointer(probs),
            ctypes.c_int(self.stuck_steps),
            ctypes.c_int(self._where.shape[1]),
            native.pointer(self._where),
            native.pointer(self._acted),
            None if u is None else native.pointer(u),
            native.pointer(action),
        )
        return action

    def _choose(self, obs: np.ndarray, probs: np.ndarray, u: np.ndarray | None) -> np.ndarray:
        """The action from the net's probabilities (numpy; bc.c's `bc_choose` is the same):
        Carroll's anti-stuck rule, then a sample with draws `u`, or the most likely action."""
        where = _place(obs)
        if self.stuck_steps:
            probs = self._unstuck(probs, where)
        if u is not None:
            action = (probs.cumsum(1) < u[:, None]).sum(1).clip(0, N_ACTIONS - 1)
        else:
            action = probs.argmax(1)
        self._where = np.concatenate([self._where[:, 1:], where[:, None]], axis=1)
        self._acted = np.concatenate([self._acted[:, 1:], action[:, None]], axis=1)
        return action.astype(np.int64)

    def _unstuck(self, probs: np.ndarray, where: np.ndarray) -> np.ndarray:
        """Carroll's anti-stuck rule: a game whose last places all equal this one plays its
        probabilities without the actions taken there, renormalised."""
        stuck = (self._where == where[:, None]).all(1)
        if not stuck.any():
            return probs
        blocked = np.zeros_like(probs, bool)
        rows = np.repeat(np.flatnonzero(stuck), self._acted.shape[1])
        blocked[rows, self._acted[stuck].reshape(-1)] = True
        p = np.where(blocked, 0.0, probs)
        total = p.sum(1, keepdims=True)
        # If the net puts no mass elsewhere, choose uniformly among the other actions.
        p = np.where(
            total > 0,
            p / np.where(total > 0, total, 1),
            ~blocked / (~blocked).sum(1, keepdims=True),
        )
        return np.where(stuck[:, None], p, probs)


def _place(obs: np.ndarray) -> np.ndarray:
    """(B,) where each game's acting player is: cell * 4 + facing."""
    n = obs.shape[0]
    flat = obs.reshape(n, -1, N_CHANNELS)
    cell = flat[:, :, 0].argmax(1)
    return cell * 4 + flat[np.arange(n), cell, 2:6].argmax(1)


def bc_partner(layout: str, checkpoint: str) -> BCAgent:
    """Registry factory (`ahtbench.partners`): the BC partner at `checkpoint` (relative to the
    repository root) for `layout`."""
    return BCAgent(REPO_ROOT / checkpoint, layout=layout)
