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
    ppo-bc      PPO_BC (Carroll et al. 2019): best response to the train-split BC human.
    fcp         FCP(8) (Strouse et al. 2021): best response to self-play seeds 0-7, each at its
                initial policy, its half-return checkpoint and its final one (24 partners).
An entry is a list of train-visible partner names (`Entry.partners`); the population agents among
them are trained first, every other one must be registered train-visible (`check_partners`).
Every entry is trained for each of TRAINING_SEEDS over the same population (`train.population`);
training seed 0 is `<key>.pt`, the others `<key>-seed<k>.pt`. An interrupted command resumes
(`train.runs`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from ahtbench import nets
from ahtbench.errors import UserError
from ahtbench.partners import (
    REGISTRY,
    REPO_ROOT,
    SELF_PLAY_INDEX,
    PartnerError,
    PartnerRegistry,
    spec_from_dict,
)
from ahtbench.train.entries import (
    ENTRIES,
    HELD_OUT_SP_SEEDS,
    TRAINING_SEEDS,
    Budget,
    Entry,
    self_play_seed,
)
from ahtbench.train.partner_pool import PartnerPool
from ahtbench.train.population import (
    population_seeds,
    read_index,
    train_self_play,
    write_index,
)
from ahtbench.train.ppo import PPOConfig, save_curve, train
from ahtbench.train.runs import (
    bind_progress,
    checkpoint_resume_file,
    read_curve,
    recipe_extra,
    relative_path,
    run_config,
    save_run,
    trained_with,
)


def policy_partner(layout: str, checkpoint: str) -> nets.PolicyAgent:
    """Partner factory for checkpoints of our trainers (registered by `register_self_play`)."""
    path = Path(checkpoint)
    return nets.PolicyAgent.from_checkpoint(path if path.is_absolute() else REPO_ROOT / path)


def training_registry(population_specs: dict[str, dict]) -> PartnerRegistry:
    """The registry best responses load their partners from: every registered partner, with
    this run's population agents (`train_self_play`'s specs) in place of any of the same id."""
    registry = PartnerRegistry()
    for spec in REGISTRY.specs.values():
        if spec.id not in population_specs:
            registry.register(spec)
    for d in population_specs.values():
        registry.register(spec_from_dict(d))
    return registry


def check_partners(entry: Entry, layout: str) -> None:
    """Refuse, before anything trains, an entry whose partner list names a held-out or unknown
    partner (population agents are trained by the run, from train-visible seeds only).

    Raises:
        UserError: one line naming the partner.
    """
    for name, pid in zip(entry.partners, entry.partner_ids(layout), strict=True):
        seed = self_play_seed(name)
        if seed is not None:
            if seed in HELD_OUT_SP_SEEDS:
                raise UserError(
                    f"entry {entry.key!r}: partner {pid!r} is a held-out self-play seed; "
                    "training may use train-visible partners only"
                )
            continue
        try:
            spec = REGISTRY.get_spec(pid)
        except PartnerError as err:
            raise UserError(f"entry {entry.key!r}: {err}") from None
        if spec.held_out:
            raise UserError(
                f"entry {entry.key!r}: partner {pid!r} is held out for evaluation and may not "
                "be used in training; pick a train-visible one (`ahtbench partners list --split "
                "train-visible`)"
            )


def best_response_config(
    layout: str, entry: Entry, budget: Budget, training_seed: int
) -> PPOConfig:
    """The PPO config of `entry`'s best response of `training_seed` (PPO seed 1 + k); games are
    a multiple of the partners, so that each plays an equal share."""
    n = len(entry.partners)
    games = max(budget.games, n) // n * n
    return run_config(layout, budget, "br_steps", games=games, seed=1 + training_seed)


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
    ids = entry.partner_ids(layout)
    partners = [registry.load_for_training(i) for i in ids]  # refuses held-out ids
    pool = PartnerPool(partners, layout, entry.speeds, ids)
    config = best_response_config(layout, entry, budget, training_seed)
    result = train(
        config,
        partners=pool,
        on_update=progress,
        resume_file=checkpoint_resume_file(path),
        save_every_s=save_every_s,
    )
    return save_run(
        path,
        result.net.member(0),
        layout,
        config,
        config.seed,
        result.env_steps,
        result.seconds,  # with the attempts it resumed, as in the curve
        result.curve,
        {
            "entry": entry.key,
            "label": entry.label,
            "training_seed": training_seed,
            "partners": ids,
            # what each partner was, so that its train fit is played with the same weights
            "partner_sha256": {i: registry.get_spec(i).sha256 for i in ids},
            "speeds": list(entry.speeds),
            **recipe_extra(layout, budget),
        },
    )


def check_request(
    layouts: Sequence[str], entry_keys: Sequence[str], training_seeds: Sequence[int]
) -> None:
    """Refuse, in one line and before anything trains, unknown entries or training seeds and an
    entry naming a partner that is held out or unknown.

    Raises:
        UserError
    """
    unknown = [k for k in entry_keys if k not in ENTRIES]
    if unknown:
        raise UserError(f"unknown entry {unknown[0]!r}: choose from {', '.join(ENTRIES)}")
    for layout in layouts:
        for key in entry_keys:
            check_partners(ENTRIES[key], layout)
    if not training_seeds or set(training_seeds) - set(TRAINING_SEEDS):
        raise UserError(
            f"training seeds must be among {', '.join(map(str, TRAINING_SEEDS))}; "
            f"got {', '.join(map(str, training_seeds)) or 'none'}"
        )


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
) -> list[dict]:
    """Train what the entries need on each layout and write their checkpoints, in this process
    (or `workers` processes of one layout each); `ahtbench.backends.training.train_reference`
    also runs them on a Ray cluster, with the same files.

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

    Returns:
        one summary row per entry: layout, entry, label, path, env steps, wall time.
    """
    check_request(layouts, entry_keys, training_seeds)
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
        progress=bind_progress(progress, task, recipe.sp_steps * len(seeds)),
    )
    registry = training_registry(specs)
    for entry in entries:
        for k in training_seeds:
            path = out / entry.checkpoint_name(k)
            if not entry_done(path, layout, entry, budget, k, out / "population"):
                if entry.is_best_response:
                    label = entry.label if k == 0 else f"{entry.label} seed {k}"
                    train_best_response(
                        layout,
                        entry,
                        budget,
                        path,
                        registry,
                        bind_progress(progress, f"{layout}: {label}", recipe.br_steps),
                        training_seed=k,
                    )
                else:
                    copy_self_play_entry(out / "population" / f"sp-s{k}.pt", path, entry, k)
            manifest = nets.read_manifest(path)
            rows.append(
                {
                    "layout": layout,
                    "entry": entry.key,
                    "label": entry.label,
                    "training_seed": k,
                    "path": relative_path(path),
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
            progress=bind_progress(
                progress, f"{layout}: held-out self-play", recipe.sp_steps * len(HELD_OUT_SP_SEEDS)
            ),
        )
    return rows, held


def entry_done(
    path: Path, layout: str, entry: Entry, budget: Budget, k: int, population: Path
) -> bool:
    if entry.is_best_response:
        return trained_with(
            path,
            best_response_config(layout, entry, budget, k),
            partners=entry.partner_ids(layout),
            speeds=list(entry.speeds),
        )
    try:  # SP: a copy of population agent k as it is now
        source = nets.read_manifest(population / f"sp-s{k}.pt")
        return nets.read_manifest(path).extra.get("source_sha256") == source.sha256
    except (nets.CheckpointError, OSError):
        return False


def copy_self_play_entry(source: Path, path: Path, entry: Entry, training_seed: int) -> None:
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
            "copied_from": relative_path(source),
            "source_sha256": manifest.sha256,
        },
    )
    save_curve(path.with_suffix(".csv"), read_curve(source.with_suffix(".csv")))
