"""The reference entries and how `ahtbench train-reference` rebuilds them.

Entries (all trained by `ppo.train` with the default config):
    sp          SP: one self-play agent (training seed 0).
    br8/16/32   BR(N): best response to the self-play agents of training seeds 0..N-1.
    br-hspeed   BR(H_speed): best response to self-play agent 0 slowed by a speed prior: in each
                game it acts with probability p drawn from SPEEDS (the seed paper used p = 1 and
                p = 0 from a single SP model; the intermediate speeds are ours).
    br-hgamma   BR(H_gamma): best response to self-play agents trained with low discount factors
                LOW_GAMMAS (the time-discounting prior the seed paper left for future work).

Self-play agents are registered as train-visible partners (`sp-s<seed>/<layout>-v1`) and best
responses load them through `partners.load_for_training`, the loader that refuses held-out ids.
Held-out self-play partners are trained from seeds in HELD_OUT_SP_SEEDS, which no training
population uses, and registered held out. The specs of all self-play partners are kept in
`partners/self-play.json`, which `partners.py` reads.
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
from ahtbench.errors import UserError
from ahtbench.partners import REPO_ROOT, SELF_PLAY_INDEX, PartnerRegistry, spec_from_dict
from ahtbench.train.entries import (
    ENTRIES,
    HELD_OUT_SP_SEEDS,
    LOW_GAMMA_SEEDS,
    LOW_GAMMAS,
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


def train_self_play(
    layout: str,
    seeds: Sequence[int],
    budget: Budget,
    out_dir: Path,
    held_out: bool = False,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Train the missing self-play agents of `seeds` (in batched groups); returns their specs
    (dicts for the self-play index) by partner id. Existing checkpoints are kept.

    Args:
        progress: called after every update with a learning-curve row whose env_steps counts
            the steps of all agents trained so far in this call.
    """
    if not held_out and set(seeds) & set(HELD_OUT_SP_SEEDS):
        raise UserError(
            f"seeds {sorted(set(seeds) & set(HELD_OUT_SP_SEEDS))} are reserved for "
            "held-out self-play partners"
        )
    paths = {s: out_dir / f"sp-s{s}.pt" for s in seeds}
    missing = [s for s in seeds if not paths[s].is_file()]
    config = PPOConfig(
        layout=layout,
        env_steps=budget.sp_steps,
        games=budget.games,
        rollout_steps=budget.rollout_steps,
    )
    done = 0  # env steps of the agents trained so far in this call, for `progress`
    for group in [
        missing[i : i + POPULATION_GROUP] for i in range(0, len(missing), POPULATION_GROUP)
    ]:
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
            resume_file=out_dir / f"population-{_short_hash(group)}.resume.pt",
        )
        seconds = time.perf_counter() - start
        done += result.env_steps * len(group)
        for i, s in enumerate(group):
            _save(
                paths[s],
                result.net.member(i),
                layout,
                replace(config, gamma=_gamma_of(s)),
                s,
                result.env_steps,
                seconds / len(group),
                result.curve,
                {"population": group, "budget": budget.name},
            )
    specs = {}
    for s in seeds:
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


def train_best_response(
    layout: str,
    entry: Entry,
    budget: Budget,
    path: Path,
    registry,
    progress: Callable[[dict], None] | None = None,
) -> nets.Manifest:
    """Train one best-response entry against its partners, loaded by id through the training
    loader (which refuses held-out partners)."""
    ids = [sp_partner_id(s, layout) for s in entry.partner_seeds]
    pool = PartnerPool(
        [registry.load_for_training(i).model for i in ids], layout, entry.speeds, ids
    )
    games = max(budget.games, len(ids)) // len(ids) * len(ids)
    config = PPOConfig(
        layout=layout,
        env_steps=budget.br_steps,
        games=games,
        rollout_steps=budget.rollout_steps,
        seed=1,
    )
    start = time.perf_counter()
    result = train(
        config, partners=pool, on_update=progress, resume_file=path.with_suffix(".resume.pt")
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
            "partners": ids,
            "speeds": list(entry.speeds),
            "budget": budget.name,
        },
    )


def read_index(path: Path = SELF_PLAY_INDEX) -> dict[str, dict]:
    if not path.is_file():
        return {}
    return {d["id"]: d for d in json.loads(path.read_text())}


def write_index(specs: dict[str, dict], path: Path = SELF_PLAY_INDEX) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(sorted(specs.values(), key=lambda d: d["id"]), indent=1) + "\n")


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

    Returns:
        one summary row per entry: layout, entry, label, path, env steps, wall time.
    """
    unknown = [k for k in entry_keys if k not in ENTRIES]
    if unknown:
        raise UserError(f"unknown entry {unknown[0]!r}: choose from {', '.join(ENTRIES)}")
    jobs = [(layout, tuple(entry_keys), budget, out_root, held_out_dir) for layout in layouts]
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
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("spawn")
    with context.Manager() as manager:
        queue = manager.Queue()
        with ProcessPoolExecutor(
            workers, mp_context=context, initializer=_init_worker, initargs=(threads,)
        ) as pool:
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
    progress: Callable[[str, int, dict], None] | None,
) -> tuple[list[dict], dict]:
    """One layout's entries (and held-out partners): (summary rows, held-out specs by id)."""
    rows = []
    out = out_root / layout
    entries = [ENTRIES[k] for k in entry_keys]
    seeds = sorted({s for e in entries for s in (e.partner_seeds or (0,))})
    task = f"{layout}: self-play population ({len(seeds)} agents)"
    specs = train_self_play(
        layout,
        seeds,
        budget,
        out / "population",
        progress=_bind(progress, task, budget.sp_steps * len(seeds)),
    )
    registry = PartnerRegistry()
    for d in specs.values():
        registry.register(spec_from_dict(d))
    for entry in entries:
        path = out / f"{entry.key}.pt"
        if not path.is_file():
            if entry.is_best_response:
                train_best_response(
                    layout,
                    entry,
                    budget,
                    path,
                    registry,
                    _bind(progress, f"{layout}: {entry.label}", budget.br_steps),
                )
            else:
                _copy_self_play_entry(out / "population" / "sp-s0.pt", path, entry)
        manifest = nets.read_manifest(path)
        rows.append(
            {
                "layout": layout,
                "entry": entry.key,
                "label": entry.label,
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
                progress, f"{layout}: held-out self-play", budget.sp_steps * len(HELD_OUT_SP_SEEDS)
            ),
        )
    return rows, held


def _copy_self_play_entry(source: Path, path: Path, entry: Entry) -> None:
    """The SP entry is self-play agent 0, saved again under the entry's name."""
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
            "copied_from": _relative(source),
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
