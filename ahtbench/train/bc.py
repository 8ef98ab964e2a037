"""Behaviour cloning of the human games: a small MLP per layout and split, and the agent playing it.

Per layout, the human *train* split gives ``bc-train/<layout>-v1`` (train-visible: what reference
entries may train with) and the *test* split gives ``human-proxy/<layout>-v1`` (held-out: the
proxy human the leaderboard scores against), as in Carroll et al. (2019).

Choices, top to bottom:

* Features (`hand_features`, the default): Carroll et al.'s kind of hand-made features, computed
  from the acting seat's observation alone (own player first, so one net plays either seat):
  facing, held item, the offset and walking distance to the nearest onion source, plate source,
  soup, serving spot, empty counter, pot that takes an onion and busy pot, every pot's contents
  and timer, blocked neighbours, for both players, and the partner's offset and own cell. The
  flattened observation (`grid_features`: the 17 channels that change during a game; no urgency
  flag, which the 1200-step human games never had) is the alternative; it cloned as well but
  played no better in our measurements.
* Samples: the recorded transitions from both players' perspectives, less the frames in which
  both players stayed (about a third of all frames; the data flags them ``is_wait``): nobody
  pressed a key in them, from the idle seconds before a round starts to joint pauses. Kept, they
  teach the net to stay at moments no feature can predict, and its returns fall far below the
  humans' (compare ``ahtbench train-partners bc --keep-joint-waits --out DIR`` with
  ``ahtbench report-bc --partner-dir DIR``). A player's own stays while the partner acts are
  kept.
* Validation: whole 100-step blocks of the trials (15% of them, chosen by a seed), not single
  steps, so that neighbouring, nearly identical steps do not leak into the validation set;
  training stops when the validation cross-entropy has not improved for `patience` epochs and
  keeps the best epoch's weights.
* Net: Carroll's 64-64 MLP (ReLU), Adam, cross-entropy.
* Seeds: one net per training seed (five); the one whose BC self-play return is the median of
  the five is kept, so one unlucky initialisation does not decide the partner. (Carroll et al.
  also trained five seeds, then picked one per model by hand from their self-play returns.)
  Self-play uses only the net's own split, so the choice never looks at the other split.
* Play: actions are sampled from the predicted distribution. Carroll's anti-stuck rule: when the
  player's position and facing have not changed for the last `stuck_steps` steps, the actions it
  took in those steps get probability 0 and the rest are renormalised. ``ahtbench report-bc``
  measures every pair with and without it.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ahtbench import __version__
from ahtbench.errors import UserError
from ahtbench.humans import data as humandata
from ahtbench.overcooked.engine import DIRECTION_XY, N_ACTIONS, Action
from ahtbench.overcooked.layouts import LAYOUTS, Layout, Tile, get_layout
from ahtbench.overcooked.observe import N_CHANNELS, observe
from ahtbench.overcooked.paths import UNREACHABLE, path_tables

REPO_ROOT = Path(__file__).resolve().parents[2]
PARTNER_DIR = REPO_ROOT / "partners" / "bc"
VERSION = 1
# Human data split -> (partner id prefix, registry split).
KINDS = {"train": ("bc-train", "train-visible"), "test": ("human-proxy", "held-out")}

FEATURE_CHANNELS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 16, 18, 20, 21, 22, 23)
_SCALE = np.ones(N_CHANNELS, np.float32)
_SCALE[[16, 18]] = 1 / 3  # onions: 0..3
_SCALE[20] = 1 / 20  # cooking time left: 0..19
_SCALE = _SCALE[list(FEATURE_CHANNELS)]


@dataclass(frozen=True)
class BCConfig:
    """Everything that decides a trained BC net (recorded in its manifest)."""

    features: str = "hand"
    """input features: "hand" (`hand_features`) or "grid" (`grid_features`)"""
    drop_joint_waits: bool = True
    """leave out the frames in which both players stayed (the data's ``is_wait``)"""
    hidden: tuple[int, ...] = (64, 64)
    """hidden layer sizes of the MLP"""
    lr: float = 1e-3
    """Adam learning rate"""
    batch_size: int = 64
    """minibatch size"""
    max_epochs: int = 100
    """upper bound on training epochs"""
    patience: int = 10
    """stop after this many epochs without a better validation score"""
    stop_on: str = "cross_entropy"
    """the validation score of early stopping: "cross_entropy" (lower is better) or
    "accuracy" (higher is better)"""
    val_fraction: float = 0.15
    """share of 100-step trial blocks held out for validation"""
    val_block: int = 100
    """length in steps of a validation block"""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """training seeds (initialisation and minibatch order); one net is trained per seed"""
    split_seed: int = 0
    """seed of the validation split (the same blocks for every training seed)"""
    selection_episodes: int = 100
    """self-play episodes per seed for choosing among the seeds' nets (the median is kept)"""


@dataclass(frozen=True)
class PlayConfig:
    """How a trained net is played (recorded in the manifest, used by `BCAgent`)."""

    stochastic: bool = True
    """sample actions from the predicted distribution (else take the most likely)"""
    stuck_steps: int = 3
    """Carroll's anti-stuck rule after this many unchanged steps; 0 turns it off"""


def partner_id(split: str, layout: str) -> str:
    """``bc-train/<layout>-v1`` for the train split, ``human-proxy/<layout>-v1`` for test."""
    return f"{KINDS[split][0]}/{layout}-v{VERSION}"


def checkpoint_path(split: str, layout: str) -> Path:
    return PARTNER_DIR / KINDS[split][0] / f"{layout}-v{VERSION}.pt"


def manifest_path(split: str, layout: str) -> Path:
    return checkpoint_path(split, layout).with_suffix(".json")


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


def hand_features(obs: np.ndarray, layout: Layout) -> np.ndarray:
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


def dataset(
    games: humandata.HumanGames,
    kind: str = "hand",
    drop_joint_waits: bool = False,
    val_block: int = BCConfig.val_block,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both seats' samples of a layout's games (only the people's seats where
    `games.is_human` says which).

    Args:
        games: one layout's recorded transitions.
        kind: the features (`FEATURES`).
        drop_joint_waits: leave out the transitions in which both players stayed.
        val_block: the length in steps of the blocks that the validation split draws.

    Returns:
        (features (2N, F) float32, actions (2N,) int64, block (2N,) int64 id of the sample's
        trial block, for the validation split).
    """
    keep = ~(games.actions == Action.STAY).all(1) if drop_joint_waits else slice(None)
    obs = observe(games.states[keep])  # (2, N, H, W, 26)
    x = np.concatenate([features(obs[0], games.layout, kind), features(obs[1], games.layout, kind)])
    actions = games.actions[keep]
    y = np.concatenate([actions[:, 0], actions[:, 1]])
    block = games.trial[keep] * 100_000 + games.step[keep] // val_block
    block = np.concatenate([block, block])
    if games.is_human is not None:  # games of a person with an agent: the person's seat only
        human = np.concatenate([games.is_human[keep, 0], games.is_human[keep, 1]])
        x, y, block = x[human], y[human], block[human]
    return x, y, block


def _split(block: np.ndarray, config: BCConfig) -> np.ndarray:
    """Boolean mask of validation samples: a seeded choice of whole blocks."""
    blocks = np.unique(block)
    rng = np.random.default_rng(config.split_seed)
    n_val = max(1, round(config.val_fraction * blocks.size))
    val_blocks = rng.choice(blocks, size=n_val, replace=False)
    return np.isin(block, val_blocks)


# -- training ------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    net: nn.Sequential
    epochs: int
    best_epoch: int
    train_accuracy: float
    val_accuracy: float
    val_cross_entropy: float
    history: list[dict] = field(default_factory=list)


def evaluate_net(net: nn.Module, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(accuracy of the most likely action, mean cross-entropy in nats) on samples."""
    with torch.no_grad():
        logits = net(torch.from_numpy(x))
        target = torch.from_numpy(y)
        ce = nn.functional.cross_entropy(logits, target).item()
        acc = (logits.argmax(1) == target).float().mean().item()
    return acc, ce


def train(
    x: np.ndarray, y: np.ndarray, block: np.ndarray, config: BCConfig, seed: int = 0
) -> TrainResult:
    """Fit the MLP with early stopping on the validation blocks; deterministic given the seed."""
    torch.manual_seed(seed)
    val = _split(block, config)
    xt, yt = torch.from_numpy(x[~val]), torch.from_numpy(y[~val])
    net = make_net(x.shape[1], config.hidden)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    gen = torch.Generator().manual_seed(seed)
    best = (float("inf"), 0, None)
    history = []
    epoch = 0
    for epoch in range(1, config.max_epochs + 1):
        net.train()
        for idx in torch.randperm(len(yt), generator=gen).split(config.batch_size):
            loss = nn.functional.cross_entropy(net(xt[idx]), yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        net.eval()
        val_acc, val_ce = evaluate_net(net, x[val], y[val])
        history.append({"epoch": epoch, "val_accuracy": val_acc, "val_cross_entropy": val_ce})
        score = val_ce if config.stop_on == "cross_entropy" else -val_acc
        if score < best[0]:
            best = (score, epoch, {k: v.clone() for k, v in net.state_dict().items()})
        elif epoch - best[1] >= config.patience:
            break
    net.load_state_dict(best[2])
    net.eval()
    train_acc, _ = evaluate_net(net, x[~val], y[~val])
    val_acc, val_ce = evaluate_net(net, x[val], y[val])
    return TrainResult(net, epoch, best[1], train_acc, val_acc, val_ce, history)


def _code_sha256() -> str:
    digest = hashlib.sha256()
    for module in (
        "train/bc.py",
        "humans/data.py",
        "overcooked/observe.py",
        "overcooked/engine.py",
    ):
        digest.update((REPO_ROOT / "ahtbench" / module).read_bytes())
    return digest.hexdigest()


def _save(net: nn.Sequential, path: Path) -> str:
    """Write the weights (tensors only, so loading needs no pickle of code); returns sha256."""
    buf = io.BytesIO()
    torch.save({k: v.contiguous() for k, v in net.state_dict().items()}, buf)
    data = buf.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


SELECTION_GAME_SEED = 12345  # the same self-play games for every training seed


def train_partner(
    layout: str,
    split: str,
    config: BCConfig = BCConfig(),
    play: PlayConfig = PlayConfig(),
    out_dir: Path | None = None,
) -> dict:
    """Train one BC partner on one split of one layout's human games, write checkpoint and
    manifest, and return the manifest.

    One net is trained per seed in ``config.seeds``; the one with the median self-play return
    (ties: the lower seed) is written.

    Args:
        layout: one of the five classic layouts.
        split: "train" (-> bc-train) or "test" (-> human-proxy).
        out_dir: where to write (default: the bundled ``partners/bc``).
    """
    from ahtbench.rollout import play as play_games

    torch.set_num_threads(1)
    start = time.perf_counter()
    games = humandata.load(layout, split)
    x, y, block = dataset(games, config.features, config.drop_joint_waits, config.val_block)
    val = _split(block, config)
    base = {
        "layout": layout,
        "n_features": int(x.shape[1]),
        "config": asdict(config),
        "play": asdict(play),
    }
    candidates = []
    for seed in config.seeds:
        result = train(x, y, block, config, seed)
        agent = BCAgent.from_net(result.net, base)
        twin = BCAgent.from_net(result.net, base)
        sp = play_games(layout, agent, twin, config.selection_episodes, SELECTION_GAME_SEED)
        candidates.append((float(sp.returns.mean()), seed, result))
    ranked = sorted(candidates, key=lambda c: (c[0], c[1]))
    _, seed, result = ranked[(len(ranked) - 1) // 2]
    ckpt = checkpoint_path(split, layout)
    if out_dir is not None:
        ckpt = Path(out_dir) / ckpt.relative_to(PARTNER_DIR)
    file_sha = _save(result.net, ckpt)
    manifest = {
        "id": partner_id(split, layout),
        "registry_split": KINDS[split][1],
        **base,
        "human_data": {
            "split": split,
            "source": f"{humandata.PACKAGE} clean_{split}_trials.pickle",
            "source_sha256": humandata.PICKLE_SHA256[split],
            "converted_sha256": humandata.content_sha256(split),
            "trials": games.n_trials,
            "transitions": games.n_transitions,
        },
        "seed": seed,
        "epochs": result.epochs,
        "best_epoch": result.best_epoch,
        "samples": {"train": int((~val).sum()), "validation": int(val.sum())},
        "train_accuracy": round(result.train_accuracy, 6),
        "val_accuracy": round(result.val_accuracy, 6),
        "val_cross_entropy": round(result.val_cross_entropy, 6),
        "seed_selection": {
            "rule": "median BC self-play return over the training seeds",
            "episodes": config.selection_episodes,
            "game_seed": SELECTION_GAME_SEED,
            "candidates": [
                {
                    "seed": sd,
                    "self_play_return": round(ret, 3),
                    "best_epoch": r.best_epoch,
                    "val_cross_entropy": round(r.val_cross_entropy, 6),
                }
                for ret, sd, r in candidates
            ],
        },
        "wall_time_s": round(time.perf_counter() - start, 2),
        "code_version": {
            "ahtbench": __version__,
            "sha256": _code_sha256(),
            "torch": torch.__version__,
        },
        "checkpoint": ckpt.name,
        "file_sha256": file_sha,
    }
    ckpt.with_suffix(".json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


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
        with torch.no_grad():
            x = features(obs, self.layout, self.feature_kind)
            logits = self.net(torch.from_numpy(x))
            return torch.softmax(logits.double(), dim=1).numpy()

    def act(self, obs: np.ndarray) -> np.ndarray:
        probs = self.probabilities(obs)
        n = obs.shape[0]
        if self._where.shape[0] != n:
            self.reset(n, int(self._rng.integers(2**31)))
        flat = obs.reshape(n, -1, N_CHANNELS)
        cell = flat[:, :, 0].argmax(1)
        facing = flat[np.arange(n), cell, 2:6].argmax(1)
        where = cell * 4 + facing
        if self.stuck_steps:
            stuck = (self._where == where[:, None]).all(1)
            if stuck.any():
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
                probs = np.where(stuck[:, None], p, probs)
        if self.stochastic:
            u = self._rng.random(n)[:, None]
            action = (probs.cumsum(1) < u).sum(1).clip(0, N_ACTIONS - 1)
        else:
            action = probs.argmax(1)
        self._where = np.concatenate([self._where[:, 1:], where[:, None]], axis=1)
        self._acted = np.concatenate([self._acted[:, 1:], action[:, None]], axis=1)
        return action.astype(np.int64)


def bc_partner(layout: str, checkpoint: str) -> BCAgent:
    """Registry factory (`ahtbench.partners`): the BC partner at `checkpoint` (relative to the
    repository root) for `layout`."""
    return BCAgent(REPO_ROOT / checkpoint, layout=layout)


# -- quality report ------------------------------------------------------------------------------

# Carroll et al. (2019), BC + H_proxy, 400-step episodes, their two seat orders (the paper's
# numbers, not measured here).
CARROLL_BC_HPROXY = {
    "cramped_room": (103.5, 110.0),
    "asymmetric_advantages": (136.5, 137.5),
    "coordination_ring": (59.0, 70.0),
    "forced_coordination": (20.5, 31.0),
    "counter_circuit": (38.0, 44.0),
}
TOLERANCE = 0.30  # acceptance band around the paper's mean of the two seat orders


def mean_ci95(x: np.ndarray) -> dict:
    """Mean of (N,) returns with a normal-approximation 95% interval (1.96 standard errors)."""
    x = np.asarray(x, np.float64)
    se = x.std(ddof=1) / np.sqrt(x.size) if x.size > 1 else float("nan")
    m = float(x.mean())
    return {"mean": m, "ci95": [m - 1.96 * se, m + 1.96 * se], "n": int(x.size)}


def _returns(layout: str, a, b, n: int, seed: int) -> np.ndarray:
    from ahtbench.rollout import play

    return play(layout, a, b, n, seed).returns


def quality_report(
    layout: str, episodes: int = 100, seed: int = 0, partner_dir: Path | None = None
) -> dict:
    """Held-out prediction quality and returns of the bundled BC partners of one layout.

    Args:
        layout: a classic layout with bundled ``bc-train`` and ``human-proxy`` checkpoints.
        episodes: episodes per seat order (the pooled figures use 2 * episodes).
        seed: game seed base.
        partner_dir: where the checkpoints are (default: the bundled ``partners/bc``).

    Returns:
        a JSON-ready dict: held-out accuracy / cross-entropy, self-play return, BC + H_proxy
        return per seat order and pooled with 95% intervals, the same without the anti-stuck
        rule, the human-human return per 400 steps of the test split, and the paper's numbers.
    """
    root = Path(partner_dir) if partner_dir else PARTNER_DIR

    def agent(kind: str, **kw) -> BCAgent:
        return BCAgent(root / kind / f"{layout}-v{VERSION}.pt", **kw)

    bc, proxy = agent("bc-train"), agent("human-proxy")
    out: dict = {"layout": layout, "episodes_per_seat": episodes}
    for model, data_split in ((bc, "test"), (proxy, "train")):
        games = humandata.load(layout, data_split)
        row = {"val_accuracy": model.manifest["val_accuracy"]}
        for frames, drop in (("all_frames", False), ("acting_frames", True)):
            x, y, _ = dataset(games, model.feature_kind, drop)
            acc, ce = evaluate_net(model.net, x, y)
            row[frames] = {"accuracy": acc, "cross_entropy": ce, "samples": int(y.size)}
        out[f"{model.manifest['id'].split('/')[0]}_on_{data_split}"] = row
    test = humandata.load(layout, "test")
    out["human_human_test_per_400_steps"] = float(test.reward.sum() / (test.n_transitions / 400))
    base = seed + 1000 * list(LAYOUTS).index(layout)
    out["bc_self_play"] = mean_ci95(_returns(layout, bc, agent("bc-train"), episodes, base))
    orders = [
        _returns(layout, bc, proxy, episodes, base + 1),
        _returns(layout, proxy, bc, episodes, base + 2),
    ]
    out["bc_hproxy"] = {
        "bc_seat0": mean_ci95(orders[0]),
        "bc_seat1": mean_ci95(orders[1]),
        "pooled": mean_ci95(np.concatenate(orders)),
    }
    plain = [agent("bc-train", stuck_steps=0), agent("human-proxy", stuck_steps=0)]
    out["bc_hproxy_without_antistuck"] = mean_ci95(
        np.concatenate(
            [
                _returns(layout, plain[0], plain[1], episodes, base + 1),
                _returns(layout, plain[1], plain[0], episodes, base + 2),
            ]
        )
    )
    paper = CARROLL_BC_HPROXY[layout]
    target = sum(paper) / 2
    pooled = out["bc_hproxy"]["pooled"]["mean"]
    out["paper_carroll_2019"] = {
        "bc_hproxy_seat_orders": list(paper),
        "mean": target,
        "band": [target * (1 - TOLERANCE), target * (1 + TOLERANCE)],
    }
    out["within_band"] = bool(abs(pooled - target) <= TOLERANCE * target)
    return out
