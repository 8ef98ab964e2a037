"""Playing many pairs, in this process or a pool of worker processes."""

from __future__ import annotations

import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from ahtbench.evaluate.pairs import Pair, PairOutcome, partner_seed, play_pair
from ahtbench.evaluate.partner_set import PartnerSet
from ahtbench.evaluate.references import Reference
from ahtbench.sandbox import Limits, Sandbox
from ahtbench.submission import Submission, SubmissionError


@dataclass(frozen=True)
class Task:
    """A pair to play and who plays it: a sandboxed submission or a reference (by name, played
    in-process)."""

    pair: Pair
    agent: Submission | Reference
    partners_module: str
    limits: Limits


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
        return self.sandbox.agent(layout)

    def partner(self, module: str, partner_id: str):
        if module not in self.partner_sets:
            self.partner_sets[module] = PartnerSet(module)
        partner = self.partner_sets[module].build(partner_id)
        _single_threaded_torch()
        return partner

    def play(self, task: Task) -> PairOutcome:
        pair = task.pair
        agent = self.agent(task.agent, pair.layout, task.limits)
        partner = self.partner(task.partners_module, pair.partner_id)
        return play_pair(
            agent,
            partner,
            pair.layout,
            pair.episodes,
            pair.seed,
            partner_seed(pair.seed, pair.partner_id),
        )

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


_WORKER_PLAYERS: _Players | None = None


def _worker_init() -> None:
    global _WORKER_PLAYERS
    from multiprocessing import util

    _WORKER_PLAYERS = _Players()
    util.Finalize(None, _WORKER_PLAYERS.close, exitpriority=10)


def _worker_play(task: Task) -> PairOutcome:
    return _WORKER_PLAYERS.play(task)


def play_tasks(
    tasks: Sequence[Task], workers: int = 1, players: _Players | None = None
) -> Iterator[tuple[Task, PairOutcome | SubmissionError]]:
    """Play tasks, yielding (task, outcome) as each finishes; a SubmissionError is yielded in
    place of an outcome, after which no new task starts (those already running still finish)."""
    if workers <= 1:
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
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init) as pool:
        queue = list(reversed(tasks))
        running = {}
        failed = False
        while queue or running:
            while queue and not failed and len(running) < 2 * workers:
                task = queue.pop()
                running[pool.submit(_worker_play, task)] = task
            if not running:
                break
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=lambda f: tasks.index(running[f])):
                task = running.pop(future)
                try:
                    yield task, future.result()
                except SubmissionError as err:
                    failed = True
                    yield task, err
