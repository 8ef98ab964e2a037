"""`train-reference` on Ray: population groups and best responses as Ray tasks.

The driver plans what the local command would train (`ahtbench.train.reference`) and submits
one Ray task per self-play population group (of every layout, and of the held-out partners)
and, once the population agents it plays with are in, one per best response (BR(8) need not
wait for the agents of BR(32)); each task reserves the CPUs of its torch threads. A task
trains in a scratch directory on its node, with the same functions and the same thread count
as the local command, so its checkpoints have the same bytes; what it writes comes back to the
driver, which alone writes `--out` (so no shared filesystem is assumed). A best response gets
its partners' checkpoints through the object store.

Resume state survives the loss of a node: a task sends every resume file that `ppo.train`
writes to a relay actor on the driver's node, and the driver keeps it where the local command
keeps it (`runs.work_dir`). A task gets its starting state as an argument, never by a
`ray.get` inside it: Ray lends the CPUs of a task blocked in `ray.get` to the next task, so
fetching a resume file there would run more tasks than `--workers` at once. So the driver,
not Ray, retries a task whose node died (up to `MAX_RETRIES` times), handing the new attempt
its latest copy; a rerun after the driver itself died starts from the files the driver kept.
Progress rows travel through the same relay.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ahtbench.backends import BackendChoice, open_backend
from ahtbench.backends.ray_cluster import MAX_RETRIES, BackendError, import_ray
from ahtbench.errors import UserError

CHECKPOINT_SUFFIXES = (".json", ".csv", ".pt")  # the weights last: a checkpoint counts once .pt is
PROGRESS_EVERY_S = 0.5
RELAY_POLL_S = 0.25  # how often the driver collects resume files and progress
# How often a task saves (and so sends) its resume state: PPO's 60 s unless set, e.g. lower on
# a cluster whose nodes come and go.
RESUME_EVERY_ENV = "AHTBENCH_RESUME_EVERY_S"


def resume_every_s() -> float:
    """Seconds between a training task's resume saves ($AHTBENCH_RESUME_EVERY_S, default 60)."""
    text = os.environ.get(RESUME_EVERY_ENV, "60")
    try:
        seconds = float(text)
    except ValueError:
        seconds = -1.0
    if not seconds >= 0:
        raise UserError(f"{RESUME_EVERY_ENV} must be a number of seconds >= 0, got {text!r}")
    return seconds


class TrainingRelay:
    """A Ray actor on the driver's node: the resume files and progress rows the tasks send,
    until the driver drains them."""

    def __init__(self) -> None:
        self._fresh: dict[str, bytes | None] = {}
        self._progress: list[tuple] = []

    def save_resume(self, key: str, data: bytes | None) -> None:
        self._fresh[key] = data

    def report(self, task: str, total: int, row: dict) -> None:
        self._progress.append((task, total, row))

    def drain(self) -> tuple[dict[str, bytes | None], list[tuple]]:
        """Resume files changed since the last drain (None: removed), and progress rows."""
        fresh, rows = self._fresh, self._progress
        self._fresh, self._progress = {}, []
        return fresh, rows


@dataclass(frozen=True)
class _Run:
    """One Ray task's work: a population group or one best response."""

    key: str  # names its resume file in the relay, unique in the command
    layout: str
    target: Path  # the driver's checkpoint (for a group: its folder)
    resume_file: Path  # where the local command keeps this run's resume state
    seeds: tuple[int, ...] = ()  # a population group's seeds
    held_out: bool = False


def _relay_reporter(relay, key: str, resume_file: Path, label: str, total: int) -> Callable:
    """An on_update callback that forwards new resume files and (throttled) progress rows.

    Every row it forwards carries `attempt_start`: the updates this attempt found done (0 for a
    fresh run, more for one resumed from a resume file)."""
    seen = {"mtime": None, "sent": 0.0, "start": None}

    def on_update(row: dict) -> None:
        if seen["start"] is None:
            seen["start"] = int(row["update"]) - 1
        try:
            mtime = resume_file.stat().st_mtime_ns
        except FileNotFoundError:
            mtime = None
        if mtime is not None and mtime != seen["mtime"]:
            seen["mtime"] = mtime
            relay.save_resume.remote(key, resume_file.read_bytes())
        now = time.monotonic()
        if now - seen["sent"] >= PROGRESS_EVERY_S:
            seen["sent"] = now
            relay.report.remote(label, total, {**row, "attempt_start": seen["start"]})

    return on_update


def _restore(resume: bytes | None, resume_file: Path) -> None:
    """Put the state an attempt starts from where `ppo.train` looks for it."""
    if resume is not None:
        resume_file.parent.mkdir(parents=True, exist_ok=True)
        resume_file.write_bytes(resume)


def _files_of(folder: Path, stems: Sequence[str]) -> dict[str, bytes]:
    return {
        f"{stem}{suffix}": (folder / f"{stem}{suffix}").read_bytes()
        for stem in stems
        for suffix in CHECKPOINT_SUFFIXES
        if suffix != ".csv" or (folder / f"{stem}{suffix}").is_file()  # snapshots have none
    }


def population_stems(seeds: Sequence[int], held_out: bool) -> list[str]:
    """The checkpoints a population group leaves: each agent and, unless held out, its
    snapshot checkpoints (`population.SNAPSHOT_TAGS`)."""
    from ahtbench.train.entries import SNAPSHOT_TAGS, self_play_partners

    return list(self_play_partners(seeds, ("",) if held_out else ("", *SNAPSHOT_TAGS)))


def train_group_task(
    layout: str,
    seeds: tuple[int, ...],
    budget,
    held_out: bool,
    threads: int,
    save_every_s: float,
    resume: bytes | None,
    relay,
    key: str,
) -> dict[str, bytes]:
    """A Ray task: train one self-play population group from `resume` (None: from the start);
    returns its checkpoint files."""
    import torch

    from ahtbench.train import population, runs

    torch.set_num_threads(threads)
    scratch = Path(tempfile.mkdtemp(prefix="ahtbench-population-"))
    try:
        out = scratch / "population"
        resume_file = population.group_resume_file(out, seeds)
        _restore(resume, resume_file)
        total = budget.recipe(layout).sp_steps * len(seeds)
        population.train_self_play(
            layout,
            list(seeds),
            budget,
            out,
            held_out=held_out,
            progress=_relay_reporter(relay, key, resume_file, key, total),
            save_every_s=save_every_s,
        )
        return _files_of(out, population_stems(seeds, held_out))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        shutil.rmtree(runs.work_dir(scratch / "population"), ignore_errors=True)


def train_best_response_task(
    layout: str,
    entry_key: str,
    budget,
    training_seed: int,
    threads: int,
    save_every_s: float,
    population_files: dict[str, bytes],
    resume: bytes | None,
    relay,
    key: str,
    label: str,
) -> dict[str, bytes]:
    """A Ray task: train one best response against the shipped population checkpoints, from
    `resume` (None: from the start); returns its checkpoint files."""
    import torch

    from ahtbench.train import population, reference, runs
    from ahtbench.train.entries import ENTRIES

    torch.set_num_threads(threads)
    entry = ENTRIES[entry_key]
    scratch = Path(tempfile.mkdtemp(prefix="ahtbench-best-response-"))
    try:
        pop = scratch / "population"
        pop.mkdir()
        for name, data in population_files.items():
            (pop / name).write_bytes(data)
        # All partners are present, so this only reads their manifests into specs.
        specs = population.train_self_play(layout, list(entry.self_play_seeds), budget, pop)
        registry = reference.training_registry(specs)
        path = scratch / entry.checkpoint_name(training_seed)
        resume_file = runs.checkpoint_resume_file(path)
        _restore(resume, resume_file)
        total = budget.recipe(layout).br_steps
        reference.train_best_response(
            layout,
            entry,
            budget,
            path,
            registry,
            _relay_reporter(relay, key, resume_file, label, total),
            training_seed=training_seed,
            save_every_s=save_every_s,
        )
        return _files_of(scratch, [path.stem])
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        shutil.rmtree(runs.work_dir(scratch), ignore_errors=True)


def _write_checkpoints(files: dict[str, bytes], folder: Path) -> None:
    """Write returned checkpoint files, each atomically and every .pt after its manifest."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in sorted(files, key=lambda n: n.endswith(".pt")):
        tmp = folder / (name + ".tmp")
        tmp.write_bytes(files[name])
        tmp.replace(folder / name)


def train_reference(
    layouts: Sequence[str],
    entry_keys: Sequence[str],
    budget,
    out_root: Path,
    held_out_dir: Path | None = None,
    index_path: Path | None = None,
    progress: Callable[[str, int, dict], None] | None = None,
    workers: int = 1,
    threads: int | None = None,
    training_seeds: Sequence[int] | None = None,
    backend: BackendChoice | None = None,
) -> list[dict]:
    """`ahtbench train-reference` on a backend: local (`train.reference.train_reference`, this
    process or `workers` processes of one layout each) or ray (every population group and best
    response one Ray task of `threads` CPUs, `train_reference_on_ray`); same files either way.
    Arguments as `train.reference.train_reference`'s."""
    import torch

    from ahtbench.backends import LOCAL
    from ahtbench.partners import SELF_PLAY_INDEX
    from ahtbench.train import reference
    from ahtbench.train.entries import TRAINING_SEEDS

    backend = backend or LOCAL
    index_path = index_path or SELF_PLAY_INDEX
    training_seeds = TRAINING_SEEDS if training_seeds is None else training_seeds
    reference.check_request(layouts, entry_keys, training_seeds)
    if backend.is_local:
        return reference.train_reference(
            layouts, entry_keys, budget, out_root, held_out_dir, index_path, progress,
            workers, threads, training_seeds,
        )  # fmt: skip
    return train_reference_on_ray(
        backend, layouts, entry_keys, budget, out_root, held_out_dir, index_path, progress,
        workers, threads or torch.get_num_threads(), training_seeds,
    )  # fmt: skip


def train_reference_on_ray(
    choice: BackendChoice,
    layouts: Sequence[str],
    entry_keys: Sequence[str],
    budget,
    out_root: Path,
    held_out_dir: Path | None,
    index_path: Path,
    progress: Callable[[str, int, dict], None] | None,
    workers: int,
    threads: int,
    training_seeds: Sequence[int],
) -> list[dict]:
    """`reference.train_reference` with its runs as Ray tasks of `threads` CPUs each (see the
    module docstring); same arguments, same files, same summary rows."""
    from ahtbench.train import population, reference, runs
    from ahtbench.train.entries import ENTRIES, HELD_OUT_SP_SEEDS
    from ahtbench.train.plan import seed_span

    ray = import_ray()
    save_every_s = resume_every_s()
    entries = [ENTRIES[k] for k in entry_keys]
    groups: dict[str, list[_Run]] = {layout: [] for layout in layouts}
    held_groups: list[_Run] = []
    for layout in layouts:
        config = runs.run_config(layout, budget, "sp_steps")
        populations = [(population.population_seeds(entries, training_seeds), False)]
        if held_out_dir is not None:
            populations.append((list(HELD_OUT_SP_SEEDS), True))
        for seeds, held in populations:
            folder = (held_out_dir / layout) if held else (out_root / layout / "population")
            missing = [s for s in seeds if not population.agent_done(folder, config, s, held)]
            for group in population.population_groups(missing):
                cached = population.population_cache(config, group)
                if all(population.agent_done(cached, config, s) for s in group):
                    population.train_self_play(layout, group, budget, folder, held_out=held)
                    continue  # restored from this machine's cache, as the local command does
                what = "held-out self-play" if held else "self-play"
                run = _Run(
                    key=f"{layout}: {what} seeds {seed_span(group)}",
                    layout=layout,
                    target=folder,
                    resume_file=population.group_resume_file(folder, group),
                    seeds=tuple(group),
                    held_out=held,
                )
                (held_groups if held else groups[layout]).append(run)

    with open_backend(choice, workers) as backend:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        runs_so_far = [r for layout in layouts for r in groups[layout]] + held_groups
        relay = (
            ray.remote(TrainingRelay)
            .options(
                num_cpus=0,
                scheduling_strategy=NodeAffinitySchedulingStrategy(
                    backend.driver_node_id, soft=False
                ),
            )
            .remote()
        )
        pending: dict[Future, _Run] = {}
        known: dict[str, _Run] = {r.key: r for r in runs_so_far}
        # run key -> submit one attempt of it, from the resume state given
        attempt_of: dict[str, Callable[[bytes | None], Future]] = {}
        retries: dict[str, int] = {}

        def launch(run: _Run) -> None:
            """Submit an attempt of `run` from the driver's latest copy of its resume file."""
            resume = run.resume_file.read_bytes() if run.resume_file.is_file() else None
            pending[attempt_of[run.key](resume)] = run

        def submit_group(run: _Run) -> None:
            attempt_of[run.key] = lambda resume: backend.submit(
                train_group_task,
                run.layout,
                run.seeds,
                budget,
                run.held_out,
                threads,
                save_every_s,
                resume,
                relay,
                run.key,
                cpus=threads,
                retries=0,
            )
            launch(run)

        def best_response_attempt(
            layout: str, entry_key: str, k: int, key: str, shipped
        ) -> Callable[[bytes | None], Future]:
            return lambda resume: backend.submit(
                train_best_response_task,
                layout,
                entry_key,
                budget,
                k,
                threads,
                save_every_s,
                shipped,
                resume,
                relay,
                key,
                key,
                cpus=threads,
                retries=0,
            )

        # A layout's population agents trained so far; an entry starts once its partners are
        # (a best response need not wait for the rest of the population).
        trained = {
            layout: set(population.population_seeds(entries, training_seeds))
            - {s for run in groups[layout] for s in run.seeds}
            for layout in layouts
        }
        placed: set[tuple[str, str, int]] = set()
        shipped: dict[tuple[str, str], Any] = {}

        def submit_ready_entries(layout: str) -> None:
            out = out_root / layout
            for entry in entries:
                for k in training_seeds:
                    needs = set(entry.self_play_seeds)
                    if not entry.is_best_response:
                        needs = {k}  # SP of seed k is agent k
                    if (layout, entry.key, k) in placed or not needs <= trained[layout]:
                        continue
                    placed.add((layout, entry.key, k))
                    path = out / entry.checkpoint_name(k)
                    if reference.entry_done(path, layout, entry, budget, k, out / "population"):
                        continue
                    if not entry.is_best_response:
                        reference.copy_self_play_entry(
                            out / "population" / f"sp-s{k}.pt", path, entry, k
                        )
                        continue
                    if (layout, entry.key) not in shipped:
                        shipped[layout, entry.key] = backend.share(
                            _files_of(
                                out / "population",
                                population_stems(entry.self_play_seeds, held_out=False),
                            )
                        )
                    label = entry.label if k == 0 else f"{entry.label} seed {k}"
                    run = _Run(
                        key=f"{layout}: {label}",
                        layout=layout,
                        target=path,
                        resume_file=runs.checkpoint_resume_file(path),
                    )
                    known[run.key] = run
                    attempt_of[run.key] = best_response_attempt(
                        layout, entry.key, k, run.key, shipped[layout, entry.key]
                    )
                    launch(run)

        for run in runs_so_far:
            submit_group(run)
        for layout in layouts:
            submit_ready_entries(layout)
        while pending:
            done, _ = wait(pending, timeout=RELAY_POLL_S, return_when=FIRST_COMPLETED)
            # before the failures below: a retry starts from the last state its attempt sent
            _relay_to_driver(ray.get(relay.drain.remote()), known, progress)
            for future in done:
                run = pending.pop(future)
                try:
                    files = future.result()  # a failed run fails the command; finished ones stay
                except BackendError as err:  # its worker or node died: not the run's own error
                    retries[run.key] = retries.get(run.key, 0) + 1
                    if retries[run.key] > MAX_RETRIES:
                        raise BackendError(
                            f"{run.key}: its Ray task died {MAX_RETRIES + 1} times; last: {err}"
                        ) from None
                    launch(run)
                    continue
                if run.seeds:
                    _write_checkpoints(files, run.target)
                    config = runs.run_config(run.layout, budget, "sp_steps")
                    cached = population.population_cache(config, list(run.seeds))
                    _write_checkpoints(files, cached)  # as the local command keeps them
                else:
                    _write_checkpoints(files, run.target.parent)
                run.resume_file.unlink(missing_ok=True)
                if run.seeds and not run.held_out:
                    trained[run.layout] |= set(run.seeds)
                    submit_ready_entries(run.layout)

    if held_out_dir is not None:
        held = {}
        for layout in layouts:  # every agent is in place: this only reads their manifests
            held |= population.train_self_play(
                layout, HELD_OUT_SP_SEEDS, budget, held_out_dir / layout, held_out=True
            )
        population.write_index({**population.read_index(index_path), **held}, index_path)
    return [
        _summary_row(layout, entry, k, out_root / layout / entry.checkpoint_name(k))
        for layout in layouts
        for entry in entries
        for k in training_seeds
    ]


def _relay_to_driver(drained, known: dict[str, _Run], progress) -> None:
    """Keep fresh resume files where the local command keeps them; pass progress on."""
    fresh, rows = drained
    for key, data in fresh.items():
        run = known.get(key)
        if run is None:
            continue
        if data is None:
            run.resume_file.unlink(missing_ok=True)
        else:
            run.resume_file.parent.mkdir(parents=True, exist_ok=True)
            tmp = run.resume_file.with_suffix(".tmp")
            tmp.write_bytes(data)
            tmp.replace(run.resume_file)
    if progress is not None:
        for task, total, row in rows:
            progress(task, total, row)


def _summary_row(layout: str, entry, k: int, path: Path) -> dict:
    from ahtbench import nets
    from ahtbench.train import runs

    manifest = nets.read_manifest(path)
    return {
        "layout": layout,
        "entry": entry.key,
        "label": entry.label,
        "training_seed": k,
        "path": runs.relative_path(path),
        "env_steps": manifest.steps,
        "wall_time_s": manifest.extra.get("wall_time_s"),
    }
