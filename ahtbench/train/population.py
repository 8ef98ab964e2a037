"""Self-play populations: the batched PPO self-play agents that best responses train with,
and the held-out self-play partners.

Self-play agents are registered as train-visible partners (`sp-s<seed>/<layout>-v1`) and best
responses load them through `partners.load_for_training`, the loader that refuses held-out ids.
Held-out self-play partners are trained from seeds in HELD_OUT_SP_SEEDS, which no training
population uses, and registered held out. The specs of all self-play partners are kept in
`partners/self-play.json`, which `partners.py` reads. Every agent's return with itself is
measured once and written into its manifest (`self_play_return`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from ahtbench import nets
from ahtbench.errors import UserError
from ahtbench.native import cache_dir
from ahtbench.partners import REPO_ROOT, SELF_PLAY_INDEX
from ahtbench.train.entries import (
    HELD_OUT_SP_SEEDS,
    SNAPSHOT_TAGS,
    Budget,
    Entry,
    self_play_partners,
)
from ahtbench.train.ppo import PPOConfig, Snapshot, config_dict, train
from ahtbench.train.runs import (
    bind_progress,
    copy_checkpoint,
    gamma_of,
    is_complete,
    recipe_extra,
    relative_path,
    run_config,
    save_run,
    short_hash,
    trained_with,
    work_dir,
)


def sp_partner_id(seed: int, layout: str) -> str:
    return f"sp-s{seed}/{layout}-v1"


# Every population agent keeps its weights at this many evenly spaced points of its training
# and the start (21 in all), in this machine's cache; from them its `SNAPSHOT_TAGS` checkpoints
# are chosen and saved beside it (`sp-s<seed>-init.pt`, `sp-s<seed>-half.pt`), so an entry such
# as FCP can train with any population seed at those points without retraining it.
POPULATION_SNAPSHOTS = 20


def half_return_update(snapshots: Sequence[tuple[int, float]]) -> int:
    """The update of the snapshot whose self-play return is nearest half of the final one.

    Args:
        snapshots: (update, return) pairs in update order, the last the final agent; a return
            is NaN while no episode has finished, and then never counts. A run too short to
            finish an episode (a smoke budget) has no final return: then the snapshot nearest
            half of its updates is taken.

    Returns:
        the update chosen (the earliest on a tie).
    """
    final = snapshots[-1][1]
    if math.isnan(final):
        middle = snapshots[-1][0] / 2
        return min((abs(u - middle), u) for u, _ in snapshots)[1]
    known = [(abs(r - final / 2), u) for u, r in snapshots if not math.isnan(r)]
    return min(known)[1]


def snapshot_choice(snapshots: Sequence[tuple[int, float]]) -> dict[str, int]:
    """The update kept for each of SNAPSHOT_TAGS: `init`, the initial policy (update 0);
    `half`, `half_return_update`."""
    return {"init": snapshots[0][0], "half": half_return_update(snapshots)}


def snapshot_path(folder: Path, seed: int, tag: str) -> Path:
    (name,) = self_play_partners([seed], [tag])
    return folder / f"{name}.pt"


def agent_done(folder: Path, config: PPOConfig, seed: int, held_out: bool = False) -> bool:
    """Whether population agent `seed` in `folder` is trained with `config` (its own discount)
    and, unless held out, its snapshot checkpoints are there too."""
    if not trained_with(folder / f"sp-s{seed}.pt", member_config(config, seed)):
        return False
    return held_out or all(is_complete(snapshot_path(folder, seed, t)) for t in SNAPSHOT_TAGS)


# Self-play agents train in batched groups of at most this many: on 2 cores the rate is about
# that of one batch of all of them (58.1k env steps/s in all at 8 members, 60.5k at 35, before
# the rollout ran in C: `ahtbench bench train --members K --threads 2`), with a fraction of the
# memory, and each group's agents are saved as soon as it finishes.
POPULATION_GROUP = 8


def population_cache(config: PPOConfig, group: Sequence[int]) -> Path:
    """Where finished agents of one population group are kept beside `out_dir` (their weights
    are not in the repository): keyed by everything that decides their training."""
    key = short_hash(
        [config_dict(config), list(group), [gamma_of(s) for s in group], POPULATION_SNAPSHOTS]
    )
    return cache_dir() / "train-reference" / "population" / config.layout / key


# Each self-play agent's return with itself, measured once after training on games no trainer
# saw (the learning curve of a batched population is the mean over its members) and written
# into its manifest as `self_play_return`; SELF_PLAY_THRESHOLDS gate the converged budget.
SELF_PLAY_EVAL_GAMES = 100
SELF_PLAY_EVAL_SEED = 7_777


def self_play_return(layout: str, agent: nets.PolicyAgent) -> float:
    """The mean sparse return of `agent` playing with itself over SELF_PLAY_EVAL_GAMES games
    (seed SELF_PLAY_EVAL_SEED), rounded to 0.01: what the self-play thresholds are checked on."""
    import numpy as np

    from ahtbench.rollout import play

    episodes = play(layout, agent, agent, SELF_PLAY_EVAL_GAMES, seed=SELF_PLAY_EVAL_SEED)
    return round(float(np.mean(episodes.returns)), 2)


def measure_self_play(path: Path) -> float:
    """The mean sparse return of checkpoint `path` playing with itself over
    SELF_PLAY_EVAL_GAMES games, recorded in its manifest (measured once; the weights and their
    sha256 are unchanged)."""
    from dataclasses import replace as replace_manifest

    manifest = nets.read_manifest(path)
    if "self_play_return" in manifest.extra:
        return float(manifest.extra["self_play_return"])
    value = self_play_return(manifest.layout, nets.PolicyAgent.from_checkpoint(path))
    extra = {
        **manifest.extra,
        "self_play_return": value,
        "self_play_eval": {"games": SELF_PLAY_EVAL_GAMES, "seed": SELF_PLAY_EVAL_SEED},
    }
    nets.manifest_path(path).write_text(replace_manifest(manifest, extra=extra).to_json())
    return value


def member_config(config: PPOConfig, seed: int) -> PPOConfig:
    """The config recorded for population agent `seed` (its own discount)."""
    return replace(config, gamma=gamma_of(seed))


def population_groups(seeds: Sequence[int]) -> list[list[int]]:
    return [list(seeds[i : i + POPULATION_GROUP]) for i in range(0, len(seeds), POPULATION_GROUP)]


def group_resume_file(out_dir: Path, group: Sequence[int]) -> Path:
    """Where the run training population `group` into `out_dir` keeps its resume state: named
    by the agents it trains, so a resume never mixes two populations."""
    return work_dir(out_dir) / f"population-{short_hash(group)}.resume.pt"


def train_self_play(
    layout: str,
    seeds: Sequence[int],
    budget: Budget,
    out_dir: Path,
    held_out: bool = False,
    progress: Callable[[dict], None] | None = None,
    save_every_s: float = 60.0,
) -> dict:
    """Train the missing self-play agents of `seeds` (in batched groups); returns their specs
    (dicts for the self-play index) by partner id. Existing checkpoints are kept, and agents
    finished by an earlier run of the same recipe are restored from the cache.

    Args:
        progress: called after every update with a learning-curve row whose env_steps counts
            the steps of all agents trained so far in this call.
        save_every_s: seconds between saves of a run's resume state (`ppo.train`).
    """
    if not held_out and set(seeds) & set(HELD_OUT_SP_SEEDS):
        raise UserError(
            f"seeds {sorted(set(seeds) & set(HELD_OUT_SP_SEEDS))} are reserved for "
            "held-out self-play partners"
        )
    paths = {s: out_dir / f"sp-s{s}.pt" for s in seeds}
    config = run_config(layout, budget, "sp_steps")
    done = 0  # env steps of the agents trained so far in this call, for `progress`
    missing = [s for s in seeds if not agent_done(out_dir, config, s, held_out)]
    for group in population_groups(missing):
        cached = population_cache(config, group)
        if all(agent_done(cached, config, s) for s in group):
            for s in group:
                _copy_agent(cached, out_dir, s, held_out)
            continue

        def report(row, group=group, done=done):
            if progress is not None:
                progress({**row, "env_steps": done + row["env_steps"] * len(group)})

        result = train(
            config,
            members=len(group),
            gammas=[gamma_of(s) for s in group],
            seeds=group,
            on_update=report,
            resume_file=group_resume_file(out_dir, group),
            save_every_s=save_every_s,
            snapshots=POPULATION_SNAPSHOTS,
        )
        done += result.env_steps * len(group)
        for i, s in enumerate(group):
            kept = _save_snapshots(cached, layout, member_config(config, s), s, i, result)
            save_run(
                cached / f"sp-s{s}.pt",
                result.net.member(i),
                layout,
                member_config(config, s),
                s,
                result.env_steps,
                result.seconds / len(group),  # with the attempts it resumed, as in the curve
                result.curve,
                {"population": group, **recipe_extra(layout, budget), "snapshots": kept},
            )
            _copy_agent(cached, out_dir, s, held_out)
    specs = {}
    for s in seeds:
        measure_self_play(paths[s])
        manifest = nets.read_manifest(paths[s])
        specs[sp_partner_id(s, layout)] = {
            "id": sp_partner_id(s, layout),
            "category": "self-play",
            "split": "held-out" if held_out else "train-visible",
            "layout": layout,
            "factory": "ahtbench.train.reference:policy_partner",
            "params": {"checkpoint": relative_path(paths[s])},
            "asset": relative_path(paths[s]),
            "sha256": manifest.sha256,
            "description": f"PPO self-play, seed {s}, gamma {gamma_of(s)}, {budget.name} budget",
        }
        if held_out:
            continue
        for tag in SNAPSHOT_TAGS:
            path = snapshot_path(out_dir, s, tag)
            snap = nets.read_manifest(path)
            (name,) = self_play_partners([s], [tag])
            specs[f"{name}/{layout}-v1"] = {
                "id": f"{name}/{layout}-v1",
                "category": "self-play",
                "split": "train-visible",
                "layout": layout,
                "factory": "ahtbench.train.reference:policy_partner",
                "params": {"checkpoint": relative_path(path)},
                "asset": relative_path(path),
                "sha256": snap.sha256,
                "description": (
                    f"PPO self-play seed {s} at update {snap.extra['snapshot']['update']} "
                    f"({tag}), {budget.name} budget"
                ),
            }
    return specs


def _save_snapshots(
    folder: Path, layout: str, config: PPOConfig, seed: int, member: int, result
) -> list[dict]:
    """Save member `member`'s snapshots into `folder/snapshots/` and its SNAPSHOT_TAGS
    checkpoints beside it; returns the snapshot list its manifest records."""
    snaps: list[Snapshot] = result.snapshots
    choice = snapshot_choice([(x.update, x.returns[member]) for x in snaps])
    kept = []
    for x in snaps:
        model = nets.ActorCritic(result.net.config)
        model.load_state_dict(x.weights[member])
        ret = None if math.isnan(x.returns[member]) else round(x.returns[member], 2)
        extra = {
            "config": config_dict(config),
            "snapshot": {"update": x.update, "self_play_training_return": ret},
        }
        name = f"sp-s{seed}-u{x.update}.pt"
        manifest = nets.save_policy(
            folder / "snapshots" / name,
            model,
            layout=layout,
            seed=seed,
            steps=x.env_steps,
            trainer="ppo",
            extra=extra,
        )
        tags = [t for t, u in choice.items() if u == x.update]
        for tag in tags:
            copy_checkpoint(folder / "snapshots" / name, snapshot_path(folder, seed, tag))
        kept.append(
            {
                "update": x.update,
                "env_steps": x.env_steps,
                "self_play_training_return": ret,
                "sha256": manifest.sha256,
                "tags": tags,
            }
        )
    return kept


def _copy_agent(source: Path, target: Path, seed: int, held_out: bool) -> None:
    for tag in () if held_out else SNAPSHOT_TAGS:
        copy_checkpoint(snapshot_path(source, seed, tag), snapshot_path(target, seed, tag))
    copy_checkpoint(source / f"sp-s{seed}.pt", target / f"sp-s{seed}.pt")


def read_index(path: Path = SELF_PLAY_INDEX) -> dict[str, dict]:
    if not path.is_file():
        return {}
    return {d["id"]: d for d in json.loads(path.read_text())}


def write_index(specs: dict[str, dict], path: Path = SELF_PLAY_INDEX) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(sorted(specs.values(), key=lambda d: d["id"]), indent=1) + "\n")


def train_held_out_partners(
    layouts: Sequence[str],
    budget: Budget,
    out_dir: Path = REPO_ROOT / "partners" / "self-play",
    index_path: Path = SELF_PLAY_INDEX,
    progress: Callable[[str, int, dict], None] | None = None,
) -> dict[str, dict]:
    """Train the held-out self-play partners (seeds HELD_OUT_SP_SEEDS) of `layouts` at
    `budget`'s recipe into ``out_dir/<layout>`` and register them in `index_path`, a layout at a
    time (an interrupted run keeps the finished layouts; agents of this recipe are kept).

    Returns:
        their specs by partner id. Changing them is a new partner set: bump
        `partners.PARTNER_SET_VERSION`.
    """
    specs: dict[str, dict] = {}
    for layout in layouts:
        steps = budget.recipe(layout).sp_steps * len(HELD_OUT_SP_SEEDS)
        held = train_self_play(
            layout,
            HELD_OUT_SP_SEEDS,
            budget,
            out_dir / layout,
            held_out=True,
            progress=bind_progress(progress, f"{layout}: held-out self-play", steps),
        )
        write_index({**read_index(index_path), **held}, index_path)
        specs |= held
    return specs


def population_seeds(entries: Sequence[Entry], training_seeds: Sequence[int]) -> list[int]:
    """The self-play seeds that `entries` need: their partners, and SP's training seeds."""
    needed = set()
    for e in entries:
        needed |= set(e.self_play_seeds) if e.is_best_response else set(training_seeds)
    return sorted(needed)
