"""The local backend: a pool of spawned worker processes on this machine."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any


class LocalBackend:
    """`workers` spawned processes; `cpus` is not reserved (each process is one slot).

    Spawned, not forked: a fork of a process holding torch threads or a sandbox pipe is unsafe.
    """

    remote = False

    def __init__(self, workers: int, initializer: Callable[[], None] | None = None) -> None:
        self.workers = workers
        self.slots = workers
        self._pool = ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"), initializer=initializer
        )

    def submit(self, fn: Callable[..., Any], *args: Any, cpus: int = 1) -> Future:
        return self._pool.submit(fn, *args)

    def share(self, value: Any) -> Any:
        return value

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
