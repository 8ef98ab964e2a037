"""The ray backend: every submitted call is one Ray task, on this machine or a cluster."""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from ahtbench.errors import UserError

# Ray retries a task whose worker process or node died this many times (application errors
# are never retried: a submission that fails, fails the same way again).
MAX_RETRIES = 3
CONNECT_TIMEOUT_S = 10.0
RAY_INSTALL_HINT = (
    "the ray backend needs Ray, an optional extra: pip install 'ahtbench[ray]' "
    "(or pip install -e '.[ray]' in a checkout)"
)


class BackendError(UserError):
    """A task that Ray could not run: its node kept dying, or the cluster went away."""


def import_ray():
    """The ray module, or a UserError that says how to install it."""
    try:
        import ray
    except ImportError:
        raise UserError(RAY_INSTALL_HINT) from None
    return ray


def _check_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Fail in one line, and soon, where nothing listens at a host:port address (ray.init
    itself waits minutes for a cluster that is not there)."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # "auto", ray://..., or a form Ray checks itself
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise UserError(
            f"no Ray cluster answers at {address} ({err.strerror or err}); start one there with "
            "`ray start --head`, or check --address / RAY_ADDRESS"
        ) from None


_INITIALIZED: set[str] = set()


def _run_in_worker(initializer: Callable[[], None] | None, fn: Callable[..., Any], *args: Any):
    """What each Ray task runs: the per-process initializer once, then the call."""
    if initializer is not None:
        key = f"{initializer.__module__}.{initializer.__qualname__}"
        if key not in _INITIALIZED:
            initializer()
            _INITIALIZED.add(key)
    return fn(*args)


class RayBackend:
    """Ray tasks with `cpus` CPUs each, on the cluster at `address` (else RAY_ADDRESS), or on a
    Ray instance with `workers` CPUs started here and stopped by `close`."""

    remote = True

    def __init__(
        self,
        address: str | None,
        workers: int,
        initializer: Callable[[], None] | None = None,
        max_retries: int = MAX_RETRIES,
    ) -> None:
        ray = import_ray()
        self._ray = ray
        self.max_retries = max_retries
        self._initializer = initializer
        self._owns_connection = not ray.is_initialized()
        target = address or os.environ.get("RAY_ADDRESS")
        if self._owns_connection:
            if target:
                _check_reachable(target)
            options: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": False}
            try:
                if target:
                    ray.init(address=target, **options)
                else:
                    ray.init(num_cpus=workers, include_dashboard=False, **options)
            except (ConnectionError, RuntimeError, ValueError) as err:
                where = f"the Ray cluster at {target}" if target else "a local Ray instance"
                raise UserError(
                    f"could not start or reach {where}: {' '.join(str(err).split())[:300]} "
                    "(start one with `ray start --head`)"
                ) from None
        self.address = target or "local"
        # Tasks that can run at once: the cluster's CPUs (a cluster may grow; this is a hint).
        self.slots = max(1, int(ray.cluster_resources().get("CPU", workers)))
        self._remote = ray.remote(_run_in_worker)

    @property
    def driver_node_id(self) -> str:
        return self._ray.get_runtime_context().get_node_id()

    def submit(
        self, fn: Callable[..., Any], *args: Any, cpus: int = 1, retries: int | None = None
    ) -> Future:
        """As `Backend.submit`; `retries` (default `max_retries`): how often Ray reruns the task
        with the same arguments when its worker or node dies (0 for a caller that retries
        itself, with arguments of its own)."""
        retries = self.max_retries if retries is None else retries
        ref = self._remote.options(num_cpus=cpus, max_retries=retries).remote(
            self._initializer, fn, *args
        )
        return self._unwrapped(ref, retries)

    def _unwrapped(self, ref, retries: int) -> Future:
        """A future of the task's own value or exception (not Ray's wrapper of it)."""
        exceptions = self._ray.exceptions
        future: Future = Future()

        def settle(inner: Future) -> None:
            err = inner.exception()
            if err is None:
                future.set_result(inner.result())
            elif isinstance(err, exceptions.RayTaskError) and err.cause is not None:
                future.set_exception(err.cause)
            elif isinstance(err, exceptions.RayError):
                future.set_exception(
                    BackendError(
                        f"a Ray task failed after {retries} retries: "
                        f"{' '.join(str(err).split())[:300]}"
                    )
                )
            else:
                future.set_exception(err)

        ref.future().add_done_callback(settle)
        return future

    def share(self, value: Any) -> Any:
        # An ObjectRef passed as an argument reaches the task as its value: stored once.
        return self._ray.put(value)

    def close(self) -> None:
        if self._owns_connection and self._ray.is_initialized():
            self._ray.shutdown()

    def __enter__(self) -> RayBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
