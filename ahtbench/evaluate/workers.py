"""Playing many layout batches, in this process or a pool of worker processes."""

from __future__ import annotations

import contextlib
import functools
import gc
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from ahtbench.backends import LOCAL, BackendChoice, open_backend
from ahtbench.backends.files import FileBundle
from ahtbench.evaluate.layout_batch import LayoutOutcome, TimeSplit, play_layout
from ahtbench.evaluate.pairs import Pair, partner_seed
from ahtbench.evaluate.partner_set import PartnerSet
from ahtbench.evaluate.references import Reference
from ahtbench.overcooked.layouts import get_layout
from ahtbench.sandbox import Limits, Sandbox
from ahtbench.submission import Submission, SubmissionError


@dataclass(frozen=True)
class Task:
    """The unit of work: the pairs of one layout, played as one batch (`play_layout`), and who
    plays them: a sandboxed submission or a reference (by name, played in-process).

    Attributes:
        pairs: the layout's pairs, all with the same layout, episodes and seed.
    """

    pairs: tuple[Pair, ...]
    agent: Submission | Reference
    partners_module: str
    limits: Limits

    def __post_init__(self) -> None:
        first = self.pairs[0]
        if any(
            (p.layout, p.episodes, p.seed) != (first.layout, first.episodes, first.seed)
            for p in self.pairs
        ):
            raise ValueError("a task's pairs must share their layout, episodes and seed")

    @property
    def layout(self) -> str:
        return self.pairs[0].layout

    @property
    def runs(self) -> int:
        return 2 * len(self.pairs)

    @property
    def episodes(self) -> int:
        return 2 * sum(p.episodes for p in self.pairs)

    @property
    def work(self) -> int:
        """A rough measure of the task's cost, for ordering: games times the layout's cells
        (the submission's input grows with them, and so do most partners' costs)."""
        return self.episodes * get_layout(self.layout).n_cells


def longest_first(tasks: Sequence[Task]) -> list[Task]:
    """`tasks` in decreasing order of `Task.work` (stable): the big layouts start first, so that
    no worker is left with one alone at the end while the others wait."""
    return sorted(tasks, key=lambda task: -task.work)


class _Players:
    """Per-process cache of the sandbox, reference agents and partner registry."""

    def __init__(self) -> None:
        self.sandbox: Sandbox | None = None
        self.partner_sets: dict[str, PartnerSet] = {}

    def agent(self, source: Submission | Reference, layout: str, limits: Limits):
        if isinstance(source, Reference):
            return source.make(layout)
        if self.sandbox is None or self.sandbox.submission != source:
            self.close()
            self.sandbox = Sandbox(source, limits)
        # The submission loads (a fresh process imports torch, often seconds) while the
        # partners are built.
        self.sandbox.prefetch(layout)
        return self.sandbox.agent(layout)

    def partner(self, module: str, partner_id: str):
        if module not in self.partner_sets:
            self.partner_sets[module] = PartnerSet(module)
        partner = self.partner_sets[module].build(partner_id)
        _single_threaded_torch()
        return partner

    def play(self, task: Task) -> LayoutOutcome:
        agent = self.agent(task.agent, task.layout, task.limits)
        partners = [self.partner(task.partners_module, p.partner_id) for p in task.pairs]
        first = task.pairs[0]
        seeds = [partner_seed(p.seed, p.partner_id) for p in task.pairs]
        _freeze_what_is_loaded()
        if not isinstance(task.agent, Reference):
            return play_layout(agent, partners, task.layout, first.episodes, first.seed, seeds)
        # A reference plays each partner alone: the chef draws from one random stream over its
        # batch, and R_ref must not depend on which partners lacked a reference together.
        alone = [
            play_layout(agent, [partner], task.layout, first.episodes, first.seed, [seed])
            for partner, seed in zip(partners, seeds, strict=True)
        ]
        split = TimeSplit()
        for outcome in alone:
            split.add(outcome.split)
        return LayoutOutcome(tuple(o.pairs[0] for o in alone), split)

    def close(self) -> None:
        if self.sandbox is not None:
            self.sandbox.close()
            self.sandbox = None


def _single_threaded_torch() -> None:
    """Partners run beside the submission process on small batches, where a second math thread
    only contends for the cores (on 2 cores it makes a small MLP several times slower)."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() > 1:
        torch.set_num_threads(1)


@functools.cache
def _freeze_what_is_loaded() -> None:
    """Before a process first plays: what it has loaded (torch's modules above all) lives to
    its end, so the garbage collector's full collections during play need not walk it. Once
    per process: a later freeze would also keep the cyclic garbage of earlier evaluations."""
    gc.collect()
    gc.freeze()


_WORKER_PLAYERS: _Players | None = None


def _worker_init() -> None:
    global _WORKER_PLAYERS
    from multiprocessing import util

    _WORKER_PLAYERS = _Players()
    util.Finalize(None, _WORKER_PLAYERS.close, exitpriority=10)


def _worker_play(task: Task, files: FileBundle | None = None) -> LayoutOutcome:
    """Play one task in a worker; with `files`, the submission is played from their copy on
    this machine (a worker of a cluster need not see the driver's disk)."""
    if files is not None and isinstance(task.agent, Submission):
        copy = files.materialize()
        task = _played_from(task, files, copy)
    return _WORKER_PLAYERS.play(task)


def _played_from(task: Task, files: FileBundle, copy: Path) -> Task:
    """`task` with its submission and declared files moved onto the worker's copy. The driver
    has checked the declared files (`ahtbench.sandbox.declared`) and the copy holds only what its
    sandbox opened, so the copy is the one folder they may lie in here (--allow-path names the
    driver's folders, not the worker's)."""
    local = files.local_path(task.agent.path, copy)
    declared = []
    for path in task.agent.files:
        try:
            declared.append(files.local_path(path, copy))
        except ValueError:  # outside every file the driver shipped: nothing of it is here
            continue
    agent = replace(task.agent, path=local, files=tuple(declared))
    return replace(task, agent=agent, limits=replace(task.limits, allowed_paths=(str(copy),)))


def _worker_started() -> None:
    """Returns as soon as a worker process is up (its initializer has run)."""


def _worker_warm(
    submission: Submission,
    layouts: Sequence[str],
    limits: Limits,
    partners_module: str,
    partner_ids: Sequence[str],
) -> None:
    """Start the worker's sandbox loading `layouts` and build the partners, so that its first
    task finds them ready. A failure is left for a task to meet: the evaluator's own loading
    reports it first."""
    players = _WORKER_PLAYERS
    try:
        for layout in layouts:
            players.agent(submission, layout, limits)  # starts the sandbox, sends the load
        for partner_id in partner_ids:
            players.partner(partners_module, partner_id)
    except Exception:  # noqa: BLE001 (see above)
        pass


class WarmPool:
    """Local worker processes started before the evaluator knows its tasks.

    Each worker loads the submission in its own sandbox (a fresh process imports torch, often
    seconds) and builds the partners while this process loads its own: without it, that load
    leaves a core idle at the start of every evaluation, and each worker pays its own start-up
    later, beside this process's play. `play_tasks` gives it tasks once every worker is warm.
    """

    def __init__(
        self,
        workers: int,
        submission: Submission,
        layouts: Sequence[str],
        limits: Limits,
        partners_module: str,
        partner_ids: Sequence[str],
    ) -> None:
        from ahtbench.backends.local import LocalBackend

        self.backend = LocalBackend(workers, _worker_init)
        args = (submission, tuple(layouts), limits, partners_module, tuple(partner_ids))
        self.ready = [self.backend.submit(_worker_warm, *args) for _ in range(workers)]

    def close(self) -> None:
        """Stop the workers; one still warming up is stopped at once (nobody needs it: the
        evaluation ended, or was interrupted, before it was ready)."""
        if all(f.done() for f in self.ready):
            self.backend.close()
        else:
            self.backend.terminate()


def submission_files(submission: Submission, inputs: Iterable[str] = ()) -> list[str]:
    """The files a worker needs to play `submission`: the file itself (with a checkpoint's
    manifest) and the files it opened while loading (`Sandbox.inputs`)."""
    paths = [str(submission.path), *inputs]
    if submission.kind == "checkpoint":
        paths.append(str(Path(submission.path).with_suffix(".json")))
    return paths


def play_tasks(
    tasks: Sequence[Task],
    workers: int = 1,
    players: _Players | None = None,
    backend: BackendChoice = LOCAL,
    files: FileBundle | None = None,
    warm: WarmPool | None = None,
) -> Iterator[tuple[Task, LayoutOutcome | SubmissionError]]:
    """Play tasks, yielding (task, outcome) as each finishes; a SubmissionError is yielded in
    place of an outcome, after which no new task starts (those already running still finish).

    Args:
        workers: local processes (with `players`, this process is one of them and plays with
            its sandbox), or the CPUs of a Ray instance started for this call.
        backend: where tasks run (`ahtbench.backends`); each task is one unit of work.
        files: what a remote worker needs to play the submission (a bundle of its
            `submission_files`), shipped through the backend's object store.
        warm: local workers started ahead (with `players`); they play in place of `workers`
            and stay open for the caller's next call.
    """
    if workers <= 1 and backend.is_local:
        own = players is None
        players = players or _Players()
        try:
            for task in tasks:
                try:
                    yield task, players.play(task)
                except SubmissionError as err:
                    yield task, err
                    return
        finally:
            if own:
                players.close()
        return
    if not tasks:
        return
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    # Locally, this process is one of the workers: its sandbox is started and has loaded every
    # layout already, which saves one worker's start-up (a process, a sandbox, its imports).
    here = players is not None and backend.is_local
    with contextlib.ExitStack() as stack:
        if warm is not None:
            pool, started = warm.backend, warm.ready
        else:
            pool = stack.enter_context(
                open_backend(backend, workers - 1 if here else workers, _worker_init)
            )
            started = [pool.submit(_worker_started)] if here else []
        this_process = stack.enter_context(ThreadPoolExecutor(1))
        shipped = pool.share(files) if pool.remote and files is not None else None
        queue = list(reversed(tasks))
        running = {}
        playing_here = None
        # The pool gets tasks once its workers have started (or warmed up): until then this
        # process plays them, so that a small evaluation never waits for a worker's start-up.
        # A local worker takes its next task when it is free (handing one over takes
        # milliseconds), so the last tasks go to whoever is free first; a remote one keeps a
        # second in hand to hide the cluster's latency.
        in_flight = pool.slots * (2 if pool.remote else 1) + here
        failed = False
        while queue or running:
            if here and playing_here is None and queue and not failed:
                task = queue.pop()
                playing_here = this_process.submit(players.play, task)
                running[playing_here] = task
            pool_ready = all(f.done() for f in started)
            while pool_ready and queue and not failed and len(running) < in_flight:
                task = queue.pop()
                running[pool.submit(_worker_play, task, shipped)] = task
            if not running:
                break
            waiting = [*running, *([] if pool_ready else started)]
            done, _ = wait(waiting, return_when=FIRST_COMPLETED)
            for future in sorted(
                (f for f in done if f in running), key=lambda f: tasks.index(running[f])
            ):
                task = running.pop(future)
                if future is playing_here:
                    playing_here = None
                try:
                    yield task, future.result()
                except SubmissionError as err:
                    failed = True
                    yield task, err
