"""The reference entries and how `ahtbench train-reference` rebuilds them.

Entries (all trained by `ppo.train`; the budget's per-layout `Recipe` may change a few PPO
fields, written into every manifest):
    sp          SP: one self-play agent (training seed k is population agent k).
    br8/16/32   BR(N): best response to the self-play agents of training seeds 0..N-1.
    br-hspeed   BR(H_speed), the seed paper's recipe: best response to self-play agent 0 acting
                with probability p = 1 or p = 0 (PAPER_SPEEDS), drawn per game.
    br-hspeed5  BR(H_speed, 5 speeds): the same with p in FIVE_SPEEDS (our variant).
    br-hgamma   BR(H_gamma): best response to self-play agents trained with low discount factors
                LOW_GAMMAS (the time-discounting prior the seed paper left for future work).
Every entry is trained for each of TRAINING_SEEDS over the same population; training seed 0 is
`<key>.pt`, the others `<key>-seed<k>.pt`.

Self-play agents are registered as train-visible partners (`sp-s<seed>/<layout>-v1`) and best
responses load them through `partners.load_for_training`, the loader that refuses held-out ids.
Held-out self-play partners are trained from seeds in HELD_OUT_SP_SEEDS, which no training
population uses, and registered held out. The specs of all self-play partners are kept in
`partners/self-play.json`, which `partners.py` reads.

Long runs survive interruption: resume state lives outside the work tree (under
`native.cache_dir()/train-reference`), and so does a copy of every finished population agent,
whose weights the repository does not keep; a rerun of the same command continues exactly.
"""

from __future__ import annotations

import hashlib
import json
import platform
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import torch

from ahtbench import __version__, nets
from ahtbench.backends import LOCAL, BackendChoice
from ahtbench.errors import UserError
from ahtbench.native import cache_dir
from ahtbench.partners import REPO_ROOT, SELF_PLAY_INDEX, PartnerRegistry, spec_from_dict
from ahtbench.train.entries import (
    ENTRIES,
    HELD_OUT_SP_SEEDS,
    LOW_GAMMA_SEEDS,
    LOW_GAMMAS,
    TRAINING_SEEDS,
    Budget,
    Entry,
)
from ahtbench.train.ppo import PartnerPool, PPOConfig, config_dict, save_curve, train


def sp_partner_id(seed: int, layout: str) -> str:
    return f"sp-s{seed}/{layout}-v1"


def policy_partner(layout: str, checkpoint: str) -> nets.PolicyAgent:
    """Partner factory for checkpoints of our trainers (registered by `register_self_play`)."""
    path = Path(checkpoint)
    return nets.PolicyAgent.from_checkpoint(path if path.is_absolute() else REPO_ROOT / path)


def _gamma_of(seed: int) -> float:
    return LOW_GAMMAS[LOW_GAMMA_SEEDS.index(seed)] if seed in LOW_GAMMA_SEEDS else 0.99


def _git_revision() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _short_hash(values) -> str:
    return hashlib.sha256(json.dumps(list(values)).encode()).hexdigest()[:12]


def _relative(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path.resolve())


def _save(
    path: Path,
    model: nets.ActorCritic,
    layout: str,
    config: PPOConfig,
    seed: int,
    env_steps: int,
    seconds: float,
    curve: list[dict],
    extra: dict,
) -> nets.Manifest:
    manifest = nets.save_policy(
        path,
        model,
        layout=layout,
        seed=seed,
        steps=env_steps,
        trainer="ppo",
        extra={
            "config": config_dict(config),
            "wall_time_s": round(seconds, 1),
            "git_revision": _git_revision(),
            "ahtbench_version": __version__,
            "machine": f"{platform.machine()} {torch.get_num_threads()} torch threads",
            **extra,
        },
    )
    save_curve(path.with_suffix(".csv"), curve)
    return manifest


# Self-play agents train in batched groups of at most this many: on 2 cores the rate is about
# that of one batch of all of them (58.1k env steps/s in all at 8 members, 60.5k at 35:
# `ahtbench bench train --members K --threads 2`), with a fraction of the memory, and each
# group's agents are saved as soon as it finishes.
POPULATION_GROUP = 8


def work_dir(out_dir: Path) -> Path:
    """Resume state of the runs writing into `out_dir`, kept outside the work tree."""
    return cache_dir() / "train-reference" / _short_hash([str(Path(out_dir).resolve())])


def _config(layout: str, budget: Budget, steps_of: str, **changes) -> PPOConfig:
    """The PPO config of one run under `budget` on `layout`: its recipe's steps and changes."""
    recipe = budget.recipe(layout)
    fields = {
        "layout": layout,
        "env_steps": getattr(recipe, steps_of),
        "games": budget.games,
        "rollout_steps": budget.rollout_steps,
        **dict(recipe.ppo),
        **changes,
    }
    return PPOConfig(**fields)


def _recipe_extra(layout: str, budget: Budget) -> dict:
    return {"budget": budget.name, "recipe_changes": dict(budget.recipe(layout).ppo)}


def _population_cache(config: PPOConfig, group: Sequence[int]) -> Path:
    """Where finished agents of one population group are kept beside `out_dir` (their weights
    are not in the repository): keyed by everything that decides their training."""
    key = _short_hash([config_dict(config), list(group), [_gamma_of(s) for s in group]])
    return cache_dir() / "train-reference" / "population" / config.layout / key


def _copy_checkpoint(source: Path, target: Path) -> None:
    import shutil

    target.parent.mkdir(parents=True, exist_ok=True)
    for suffix in (".json", ".csv", ".pt"):  # the weights last: a checkpoint counts once .pt is
        tmp = target.with_suffix(suffix + ".tmp")
        shutil.copyfile(source.with_suffix(suffix), tmp)
        tmp.replace(target.with_suffix(suffix))


def _trained_with(path: Path, config: PPOConfig, **extra) -> bool:
    """Whether `path` is a finished checkpoint trained with exactly `config` and these manifest
    `extra` values (a checkpoint of another budget or recipe is retrained, never kept under the
    new one's name)."""
    try:
        manifest = nets.read_manifest(path)
    except (nets.CheckpointError, OSError):
        return False
    recorded = manifest.extra
    return recorded.get("config") == config_dict(config) and all(
        recorded.get(k) == v for k, v in extra.items()
    )


def _is_complete(path: Path) -> bool:
    """A checkpoint whose manifest exists and whose weights match its sha256."""
    try:
        nets.read_manifest(path)
    except (nets.CheckpointError, OSError):
        return False
    return True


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


def _member_config(config: PPOConfig, seed: int) -> PPOConfig:
    """The config recorded for population agent `seed` (its own discount)."""
    return replace(config, gamma=_gamma_of(seed))


def _groups(seeds: Sequence[int]) -> list[list[int]]:
    return [list(seeds[i : i + POPULATION_GROUP]) for i in range(0, len(seeds), POPULATION_GROUP)]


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
    config = _config(layout, budget, "sp_steps")
    done = 0  # env steps of the agents trained so far in this call, for `progress`
    missing = [s for s in seeds if not _trained_with(paths[s], _member_config(config, s))]
    for group in _groups(missing):
        cached = _population_cache(config, group)
        if all(_is_complete(cached / f"sp-s{s}.pt") for s in group):
            for s in group:
                _copy_checkpoint(cached / f"sp-s{s}.pt", paths[s])
            continue
        start = time.perf_counter()

        def report(row, group=group, done=done):
            if progress is not None:
                progress({**row, "env_steps": done + row["env_steps"] * len(group)})

        result = train(
            config,
            members=len(group),
            gammas=[_gamma_of(s) for s in group],
            seeds=group,
            on_update=report,
            # Named by the agents it trains, so a resume never mixes two populations.
            resume_file=work_dir(out_dir) / f"population-{_short_hash(group)}.resume.pt",
            save_every_s=save_every_s,
        )
        seconds = time.perf_counter() - start
        done += result.env_steps * len(group)
        for i, s in enumerate(group):
            _save(
                cached / f"sp-s{s}.pt",
                result.net.member(i),
                layout,
                _member_config(config, s),
                s,
                result.env_steps,
                seconds / len(group),
                result.curve,
                {"population": group, **_recipe_extra(layout, budget)},
            )
            _copy_checkpoint(cached / f"sp-s{s}.pt", paths[s])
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
            "params": {"checkpoint": _relative(paths[s])},
            "asset": _relative(paths[s]),
            "sha256": manifest.sha256,
            "description": f"PPO self-play, seed {s}, gamma {_gamma_of(s)}, {budget.name} budget",
        }
    return specs


def best_response_config(
    layout: str, entry: Entry, budget: Budget, training_seed: int
) -> PPOConfig:
    """The PPO config of `entry`'s best response of `training_seed` (PPO seed 1 + k); games are
    a multiple of the partners, so that each plays an equal share."""
    n = len(entry.partner_seeds)
    games = max(budget.games, n) // n * n
    return _config(layout, budget, "br_steps", games=games, seed=1 + training_seed)


def train_best_response(
    layout: str,
    entry: Entry,
    budget: Budget,
    path: Path,
    registry,
    progress: Callable[[dict], None] | None = None,
    training_seed: int = 0,
    save_every_s: float = 60.0,
) -> nets.Manifest:
    """Train one best-response entry against its partners, loaded by id through the training
    loader (which refuses held-out partners). Its PPO seed is 1 + `training_seed`; its resume
    state is saved every `save_every_s` seconds."""
    ids = [sp_partner_id(s, layout) for s in entry.partner_seeds]
    pool = PartnerPool(
        [registry.load_for_training(i).model for i in ids], layout, entry.speeds, ids
    )
    config = best_response_config(layout, entry, budget, training_seed)
    start = time.perf_counter()
    result = train(
        config,
        partners=pool,
        on_update=progress,
        resume_file=work_dir(path.parent) / path.with_suffix(".resume.pt").name,
        save_every_s=save_every_s,
    )
    return _save(
        path,
        result.net.member(0),
        layout,
        config,
        config.seed,
        result.env_steps,
        time.perf_counter() - start,
        result.curve,
        {
            "entry": entry.key,
            "label": entry.label,
            "training_seed": training_seed,
            "partners": ids,
            "speeds": list(entry.speeds),
            **_recipe_extra(layout, budget),
        },
    )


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
            progress=_bind(progress, f"{layout}: held-out self-play", steps),
        )
        write_index({**read_index(index_path), **held}, index_path)
        specs |= held
    return specs


def train_reference(
    layouts: Sequence[str],
    entry_keys: Sequence[str],
    budget: Budget,
    out_root: Path,
    held_out_dir: Path | None = None,
    index_path: Path = SELF_PLAY_INDEX,
    progress: Callable[[str, int, dict], None] | None = None,
    workers: int = 1,
    threads: int | None = None,
    training_seeds: Sequence[int] = TRAINING_SEEDS,
    backend: BackendChoice = LOCAL,
) -> list[dict]:
    """Train what the entries need on each layout and write their checkpoints.

    Per layout: the self-play agents that the entries need (existing checkpoints are reused)
    under `out_root/<layout>/population/`, then each entry as `out_root/<layout>/<key>.pt`
    (+ .json manifest, .csv learning curve); an entry whose checkpoint exists is kept and a run
    in progress resumes from its last saved state, so an interrupted command picks up where it
    stopped. With `held_out_dir`, also the held-out self-play partners, registered in
    `index_path` as each layout finishes.

    Args:
        progress: called as progress(task, total_env_steps, curve_row) after every update.
        workers: layouts trained at once, each in its own process.
        threads: torch threads per worker process (default: leave torch's setting).
        training_seeds: which of TRAINING_SEEDS to train every entry for.
        backend: local (this process, or `workers` processes of one layout each) or ray (every
            population group and best response one Ray task of `threads` CPUs; see
            `ahtbench.backends.training`).

    Returns:
        one summary row per entry: layout, entry, label, path, env steps, wall time.
    """
    unknown = [k for k in entry_keys if k not in ENTRIES]
    if unknown:
        raise UserError(f"unknown entry {unknown[0]!r}: choose from {', '.join(ENTRIES)}")
    if not training_seeds or set(training_seeds) - set(TRAINING_SEEDS):
        raise UserError(
            f"training seeds must be among {', '.join(map(str, TRAINING_SEEDS))}; "
            f"got {', '.join(map(str, training_seeds)) or 'none'}"
        )
    if not backend.is_local:
        from ahtbench.backends.training import train_reference_on_ray

        return train_reference_on_ray(
            backend,
            layouts,
            entry_keys,
            budget,
            out_root,
            held_out_dir,
            index_path,
            progress,
            workers,
            threads or torch.get_num_threads(),
            training_seeds,
        )
    jobs = [
        (layout, tuple(entry_keys), budget, out_root, held_out_dir, tuple(training_seeds))
        for layout in layouts
    ]
    rows: dict[str, list[dict]] = {}

    def finish(layout: str, layout_rows: list[dict], held: dict) -> None:
        rows[layout] = layout_rows
        if held:  # written by this process only, so parallel layouts never race on the file
            write_index({**read_index(index_path), **held}, index_path)

    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            finish(job[0], *_train_layout(*job, progress))
        return [r for layout in layouts for r in rows[layout]]

    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, wait

    from ahtbench.backends.local import worker_pool

    with multiprocessing.get_context("spawn").Manager() as manager:
        queue = manager.Queue()
        with worker_pool(workers, _init_worker, (threads,)) as pool:
            pending = {pool.submit(_train_layout_in_worker, *job, queue): job[0] for job in jobs}
            while pending:
                done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                while not queue.empty():
                    if progress is not None:
                        progress(*queue.get())
                    else:
                        queue.get()
                for future in done:
                    finish(pending.pop(future), *future.result())
    return [r for layout in layouts for r in rows[layout]]


def _init_worker(threads: int | None) -> None:
    if threads is not None:
        torch.set_num_threads(max(1, threads))


def _train_layout_in_worker(*job_and_queue):
    *job, queue = job_and_queue
    return _train_layout(*job, lambda task, total, row: queue.put((task, total, row)))


def _train_layout(
    layout: str,
    entry_keys: Sequence[str],
    budget: Budget,
    out_root: Path,
    held_out_dir: Path | None,
    training_seeds: Sequence[int],
    progress: Callable[[str, int, dict], None] | None,
) -> tuple[list[dict], dict]:
    """One layout's entries (and held-out partners): (summary rows, held-out specs by id)."""
    rows = []
    out = out_root / layout
    recipe = budget.recipe(layout)
    entries = [ENTRIES[k] for k in entry_keys]
    seeds = population_seeds(entries, training_seeds)
    task = f"{layout}: self-play population ({len(seeds)} agents)"
    specs = train_self_play(
        layout,
        seeds,
        budget,
        out / "population",
        progress=_bind(progress, task, recipe.sp_steps * len(seeds)),
    )
    registry = PartnerRegistry()
    for d in specs.values():
        registry.register(spec_from_dict(d))
    for entry in entries:
        for k in training_seeds:
            path = out / entry.checkpoint_name(k)
            if not _entry_done(path, layout, entry, budget, k, out / "population"):
                if entry.is_best_response:
                    label = entry.label if k == 0 else f"{entry.label} seed {k}"
                    train_best_response(
                        layout,
                        entry,
                        budget,
                        path,
                        registry,
                        _bind(progress, f"{layout}: {label}", recipe.br_steps),
                        training_seed=k,
                    )
                else:
                    _copy_self_play_entry(out / "population" / f"sp-s{k}.pt", path, entry, k)
            manifest = nets.read_manifest(path)
            rows.append(
                {
                    "layout": layout,
                    "entry": entry.key,
                    "label": entry.label,
                    "training_seed": k,
                    "path": _relative(path),
                    "env_steps": manifest.steps,
                    "wall_time_s": manifest.extra.get("wall_time_s"),
                }
            )
    held = {}
    if held_out_dir is not None:
        held = train_self_play(
            layout,
            HELD_OUT_SP_SEEDS,
            budget,
            held_out_dir / layout,
            held_out=True,
            progress=_bind(
                progress, f"{layout}: held-out self-play", recipe.sp_steps * len(HELD_OUT_SP_SEEDS)
            ),
        )
    return rows, held


def _entry_done(
    path: Path, layout: str, entry: Entry, budget: Budget, k: int, population: Path
) -> bool:
    if entry.is_best_response:
        return _trained_with(
            path,
            best_response_config(layout, entry, budget, k),
            partners=[sp_partner_id(s, layout) for s in entry.partner_seeds],
            speeds=list(entry.speeds),
        )
    try:  # SP: a copy of population agent k as it is now
        source = nets.read_manifest(population / f"sp-s{k}.pt")
        return nets.read_manifest(path).extra.get("source_sha256") == source.sha256
    except (nets.CheckpointError, OSError):
        return False


def population_seeds(entries: Sequence[Entry], training_seeds: Sequence[int]) -> list[int]:
    """The self-play seeds that `entries` need: their partners, and SP's training seeds."""
    needed = set()
    for e in entries:
        needed |= set(e.partner_seeds) if e.is_best_response else set(training_seeds)
    return sorted(needed)


def _copy_self_play_entry(source: Path, path: Path, entry: Entry, training_seed: int) -> None:
    """SP of training seed k is self-play agent k, saved again under the entry's name."""
    model, manifest = nets.load_policy(source)
    nets.save_policy(
        path,
        model,
        layout=manifest.layout,
        seed=manifest.seed,
        steps=manifest.steps,
        trainer="ppo",
        extra={
            **manifest.extra,
            "entry": entry.key,
            "label": entry.label,
            "training_seed": training_seed,
            "copied_from": _relative(source),
            "source_sha256": manifest.sha256,
        },
    )
    save_curve(path.with_suffix(".csv"), _read_curve(source.with_suffix(".csv")))


def _bind(progress, task: str, total: int):
    if progress is None:
        return None
    return lambda row: progress(task, total, row)


def _read_curve(path: Path) -> list[dict]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))
