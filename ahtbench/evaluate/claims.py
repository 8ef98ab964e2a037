"""Reference work shared by concurrent evaluations of one results file: each pair computed once.

The reference entries' pairs (chef, floor, ...) are the same for every submission evaluated into
a file. `SharedReferences` claims the missing ones before they are played (all pairs of a task
in one transaction, so a layout's batch stays whole); pairs another live process has claimed are
not played here but waited for after this evaluation's own work (`wait`), and taken over if
their claimant dies or stops storing anything for the claim's lease (see ahtbench/store/claims.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace

from ahtbench.evaluate.references import Reference, _reference_record
from ahtbench.evaluate.workers import Task
from ahtbench.store import Store
from ahtbench.store.claims import DONE, FREE, MINE, PairClaim

POLL_S = 0.2


class SharedReferences:
    """Claims on the reference tasks of one evaluation.

    Args:
        store: the open results file.
        partner_set_version: the partner set's version (part of the reference rows' identity).
        note: shows what the evaluation waits for (a progress display's note).
    """

    def __init__(
        self, store: Store, partner_set_version: str, note: Callable[[str], None] = lambda t: None
    ) -> None:
        self.store = store
        self.partner_set_version = partner_set_version
        self.note = note
        self.waiting: list[Task] = []
        self._ids: dict[str, int] = {}

    def _key(self, task: Task, pair) -> PairClaim:
        name = task.agent.name
        if name not in self._ids:
            record = _reference_record(task.agent, self.partner_set_version)
            self._ids[name] = self.store.submission_id(record)
        return PairClaim(self._ids[name], pair.partner_id, pair.layout, pair.seed, pair.episodes)

    def _activity(self, task: Task) -> str:
        return f"computes {task.agent.name} on {task.layout} ({len(task.pairs)} partners)"

    def claim(self, tasks: Sequence[Task]) -> list[Task]:
        """The tasks this process should play: other tasks as they are, reference tasks cut to
        the pairs it claimed. Pairs claimed by another live process are kept to `wait` for."""
        mine = []
        for task in tasks:
            if not isinstance(task.agent, Reference):
                mine.append(task)
                continue
            keys = [self._key(task, pair) for pair in task.pairs]
            states = self.store.claim_pairs(keys, self._activity(task))
            ours = [p for p, s in zip(task.pairs, states, strict=True) if s == MINE]
            theirs = [p for p, s in zip(task.pairs, states, strict=True) if s not in (MINE, DONE)]
            if ours:
                mine.append(replace(task, pairs=tuple(ours)))
            if theirs:
                self.waiting.append(replace(task, pairs=tuple(theirs)))
        return mine

    def wait(self, poll_s: float = POLL_S) -> list[Task]:
        """Wait until the pairs other processes claimed are stored; return [] then. Pairs whose
        claimant died meanwhile are claimed by this process and returned (as tasks) to play."""
        while self.waiting:
            pending, self.waiting, retry = self.waiting, [], []
            for task in pending:
                states = self.store.pair_states([self._key(task, p) for p in task.pairs])
                if FREE in states:
                    retry.append(task)
                elif any(s != DONE for s in states):
                    self.waiting.append(task)
            if retry:
                taken_over = self.claim(retry)  # what is still taken goes back to waiting
                if taken_over:
                    return taken_over
            elif self.waiting:
                self.note(f"waiting for reference runs ({self.store.holders() or 'claimed'})")
                time.sleep(poll_s)
        return []
