"""Behaviour cloning of the human games: a small MLP per layout and split (the agent playing it is
`ahtbench.partners.bc.BCAgent`).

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
from ahtbench.humans import data as humandata
from ahtbench.overcooked.engine import Action
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.overcooked.observe import observe

# bc_partner is the factory the registry's BC specs name (``ahtbench.train.bc:bc_partner``), and
# the specs are the partner set's fingerprint: it is imported here so that the name resolves.
from ahtbench.partners.bc import BCAgent, PlayConfig, bc_partner, features, make_net  # noqa: F401

REPO_ROOT = Path(__file__).resolve().parents[2]
PARTNER_DIR = REPO_ROOT / "partners" / "bc"
VERSION = 1
# Human data split -> (partner id prefix, registry split).
KINDS = {"train": ("bc-train", "train-visible"), "test": ("human-proxy", "held-out")}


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


def partner_id(split: str, layout: str) -> str:
    """``bc-train/<layout>-v1`` for the train split, ``human-proxy/<layout>-v1`` for test."""
    return f"{KINDS[split][0]}/{layout}-v{VERSION}"


def checkpoint_path(split: str, layout: str) -> Path:
    return PARTNER_DIR / KINDS[split][0] / f"{layout}-v{VERSION}.pt"


def manifest_path(split: str, layout: str) -> Path:
    return checkpoint_path(split, layout).with_suffix(".json")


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
        "partners/bc.py",  # the features and the net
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
    play: PlayConfig = PlayConfig(),  # noqa: B008 -- frozen, so one shared default is safe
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
