"""The local backend: a pool of spawned worker processes on this machine."""

from __future__ import annotations

import atexit
import functools
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

# How often a worker checks that the process that started it is still alive.
PARENT_CHECK_S = 0.5


def die_with_parent(parent_pid: int, initializer: Callable[..., None] | None, *args: Any) -> None:
    """A pool worker's initializer: exit as soon as the process that started the pool is gone,
    then run `initializer(*args)`.

    A pool's workers outlive a parent killed with SIGKILL (they wait for work forever, each with
    its sandboxed submission); a daemon thread polling the parent's pid ends them instead.
    Polling, not prctl(PR_SET_PDEATHSIG): that fires when the parent *thread* that spawned the
    worker ends, which a pool does from whichever thread submits.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_CHECK_S)
        os._exit(1)

    if os.getppid() != parent_pid:  # the parent died before this worker got here
        os._exit(1)
    threading.Thread(target=watch, name="ahtbench-parent-watch", daemon=True).start()
    atexit.register(_exit_without_teardown)
    if initializer is not None:
        initializer(*args)


def _exit_without_teardown() -> None:
    """A spawned worker's last step, once the pool has told it to stop and multiprocessing's own
    exit handlers and the workers' finalizers have run: leave without the interpreter's teardown
    (with torch imported, about 0.4 s that the pool's shutdown, and so the evaluation, waits
    for). Forked children leave the same way (os._exit)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    os._exit(0)


def worker_pool(workers: int, initializer=None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """A spawn pool of `workers` processes that end when this process ends, however it ends."""
    return ProcessPoolExecutor(
        workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=functools.partial(die_with_parent, os.getpid(), initializer),
        initargs=initargs,
    )


class LocalBackend:
    """`workers` spawned processes; `cpus` is not reserved (each process is one slot).

    Spawned, not forked: a fork of a process holding torch threads or a sandbox pipe is unsafe.
    """

    remote = False

    def __init__(self, workers: int, initializer: Callable[[], None] | None = None) -> None:
        self.workers = workers
        self.slots = workers
        self._pool = worker_pool(workers, initializer)

    def submit(self, fn: Callable[..., Any], *args: Any, cpus: int = 1) -> Future:
        return self._pool.submit(fn, *args)

    def share(self, value: Any) -> Any:
        return value

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def terminate(self) -> None:
        """Stop the workers now, whatever they are doing (their sandboxes die with them)."""
        # no public way before Python 3.14's terminate_workers()
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(5)

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
