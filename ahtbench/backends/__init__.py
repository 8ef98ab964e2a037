"""Where parallel work runs: a local process pool, or a Ray cluster, behind one small API.

Every command that farms work out (`evaluate`, `leaderboard --refresh`, `train-reference`,
`partners crossplay`) submits a picklable top-level function and its arguments to a `Backend`
and gets a `concurrent.futures.Future` back, so its scheduling loop and its single writer (the
SQLite store, the checkpoint directory) are the same whichever backend runs the work:

    with open_backend(BackendChoice("ray", "10.0.0.1:6379"), workers=4) as backend:
        futures = [backend.submit(play, task, cpus=1) for task in tasks]

* `local`: a spawn `ProcessPoolExecutor` of `workers` processes on this machine (what the
  commands did before backends existed). A task's `cpus` is not reserved: each process is one
  slot, and the caller sizes its threads.
* `ray`: each submission is one Ray task reserving `cpus` CPUs, retried by Ray when its worker
  or node dies (`max_retries`). `address` (else `RAY_ADDRESS`) names a running cluster; with
  neither, a Ray instance with `workers` CPUs is started on this machine for the command and
  stopped after it. Ray is an optional extra (`pip install 'ahtbench[ray]'`).

Files a task needs that are not part of the installed package (a submission and what it loads)
reach the workers through `Backend.share` and `ahtbench.backends.files.FileBundle`: no shared
filesystem is assumed.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Protocol

from ahtbench.errors import UserError

BACKENDS = ("local", "ray")
DEFAULT_BACKEND = "local"


@dataclass(frozen=True)
class BackendChoice:
    """What the user asked for: a backend name and, for ray, the cluster address (None: use
    RAY_ADDRESS, else start a local instance)."""

    name: str = DEFAULT_BACKEND
    address: str | None = None

    def __post_init__(self) -> None:
        if self.name not in BACKENDS:
            raise UserError(f"unknown backend {self.name!r}: choose from {', '.join(BACKENDS)}")
        if self.address is not None and self.name != "ray":
            raise UserError("--address names a Ray cluster; add --backend ray")
        if self.name == "ray":  # fail before any work when the extra is missing
            from ahtbench.backends.ray_cluster import import_ray

            import_ray()

    @property
    def is_local(self) -> bool:
        return self.name == "local"


LOCAL = BackendChoice()


class Backend(Protocol):
    """Runs top-level functions on picklable arguments somewhere, one future per call."""

    #: True where tasks may run on another machine (files must be shipped, not named).
    remote: bool
    #: how many one-CPU tasks can run at once (to size what is kept in flight).
    slots: int

    def submit(self, fn: Callable[..., Any], *args: Any, cpus: int = 1) -> Future:
        """Run fn(*args); the future holds its value or the exception it raised."""
        ...

    def share(self, value: Any) -> Any:
        """A handle to pass to many submits instead of `value` (stored once, not per task)."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Backend: ...

    def __exit__(self, *exc: object) -> None: ...


def open_backend(
    choice: BackendChoice,
    workers: int,
    initializer: Callable[[], None] | None = None,
) -> Backend:
    """Start (or connect to) the chosen backend.

    Args:
        choice: local or ray (with its address).
        workers: local processes, or the CPUs of a Ray instance started here (ignored when
            joining a running cluster).
        initializer: a top-level function run once in every worker process before its first
            task (per-process caches).

    Raises:
        UserError: ray without the extra installed, or a cluster that cannot be reached.
    """
    if workers < 1:
        raise UserError(f"--workers must be at least 1, got {workers}")
    if choice.is_local:
        from ahtbench.backends.local import LocalBackend

        return LocalBackend(workers, initializer)
    from ahtbench.backends.ray_cluster import RayBackend

    return RayBackend(choice.address, workers, initializer)


def add_backend_arguments(parser: argparse.ArgumentParser | Any) -> None:
    """--backend and --address, the same on every command that farms work out."""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default=DEFAULT_BACKEND,
        help="where the work runs: local processes (default) or a Ray cluster "
        "(needs the ray extra: pip install 'ahtbench[ray]')",
    )
    parser.add_argument(
        "--address",
        metavar="ADDR",
        help="with --backend ray: the cluster's address, e.g. 10.0.0.1:6379 (default: "
        "RAY_ADDRESS, else a Ray instance with --workers CPUs started for this command)",
    )


def backend_from_args(args: argparse.Namespace) -> BackendChoice:
    """The backend a parsed command line asks for."""
    return BackendChoice(getattr(args, "backend", DEFAULT_BACKEND), getattr(args, "address", None))


def map_in_order(
    choice: BackendChoice,
    workers: int,
    fn: Callable[..., Any],
    calls: Sequence[tuple],
    cpus: int = 1,
) -> Iterator[Any]:
    """fn(*args) for every args tuple of `calls`, yielded in the order of `calls`.

    With the local backend and one worker the calls run here, one after another; otherwise all
    are submitted at once and each result is yielded as soon as it and those before it are in.
    """
    if choice.is_local and workers <= 1:
        for args in calls:
            yield fn(*args)
        return
    with open_backend(choice, workers) as backend:
        futures = [backend.submit(fn, *args, cpus=cpus) for args in calls]
        for future in futures:
            yield future.result()
