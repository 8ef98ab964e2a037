"""Kernel-enforced caps on a submission's processes and writable space, and which mechanism holds
each one at an isolation level on this machine.

* **Processes and threads** (``--proc-limit``): a cgroup of the pids controller with ``pids.max``
  where this process may create one (`ProcessCap`: root, or a delegated cgroup), at the
  ``process`` and ``bwrap`` levels; else, under bwrap run by an ordinary user, RLIMIT_NPROC set
  inside bwrap's user namespace, where Linux 5.14 and later count only that namespace's tasks
  (root is exempt from RLIMIT_NPROC, and outside a user namespace it would count every process
  of the user, the evaluator's included); else nothing.
* **Writable space** (``--disk-limit``): under bwrap one size-limited tmpfs (bubblewrap's
  ``--size``) is the private /tmp, $HOME and working directory; at every level RLIMIT_FSIZE caps
  each file the submission writes, which is all that the ``process`` level has.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

CGROUP_PREFIX = "ahtbench-"
PER_NAMESPACE_NPROC_KERNEL = (5, 14)  # ucounts: RLIMIT_NPROC counted per user namespace
SHM_MB = 64  # /dev/shm under bwrap, as Docker's default; besides --disk-limit
_RMDIR_WAIT_S = 5.0
_names = itertools.count()


def _cgroup_dirs() -> list[Path]:
    """This process's own cgroup directory in each mounted hierarchy that has the pids
    controller (cgroup v1 ``pids``, or the v2 unified hierarchy)."""
    try:
        mounts = Path("/proc/self/mountinfo").read_text().splitlines()
        own = Path("/proc/self/cgroup").read_text().splitlines()
    except OSError:
        return []
    paths = {}  # controllers ("pids", or "" for v2) -> this process's path
    for line in own:
        _, controllers, path = line.split(":", 2)
        for name in controllers.split(",") if controllers else [""]:
            paths[name] = path
    found = []
    for line in mounts:
        fields = line.split()
        sep = fields.index("-")
        root, mountpoint, fstype, options = fields[3], fields[4], fields[sep + 1], fields[-1]
        key = "" if fstype == "cgroup2" else "pids" if "pids" in options.split(",") else None
        if fstype not in ("cgroup", "cgroup2") or key is None or key not in paths:
            continue
        relative = os.path.relpath(paths[key], root)
        if not relative.startswith(os.pardir):
            found.append(Path(mountpoint) / relative)
    return found


@functools.cache
def pids_cgroup_parent() -> Path | None:
    """A cgroup of this process's in which it can make child cgroups with pids.max (tried once
    per process), or None."""
    if not sys.platform.startswith("linux"):
        return None
    for parent in _cgroup_dirs():
        probe = parent / f"{CGROUP_PREFIX}probe-{os.getpid()}"
        try:
            probe.mkdir()
        except OSError:
            continue
        try:
            if (probe / "pids.max").exists():  # v2: only where pids is in subtree_control
                _remove_orphans(parent)
                return parent
        finally:
            with contextlib.suppress(OSError):
                probe.rmdir()
    return None


def _remove_orphans(parent: Path) -> None:
    """Remove the empty cgroups that evaluators killed before their cleanup left behind (named
    after their PID; a live PID's are left alone, and a cgroup with tasks cannot be removed)."""
    for cgroup in parent.glob(f"{CGROUP_PREFIX}*"):
        named = re.fullmatch(rf"{CGROUP_PREFIX}(?:probe-)?(\d+)(?:-\d+)?", cgroup.name)
        if named and not Path(f"/proc/{named[1]}").exists():
            with contextlib.suppress(OSError):
                cgroup.rmdir()


def _kernel_counts_nproc_per_namespace() -> bool:
    try:
        release = tuple(int(p) for p in os.uname().release.split("-")[0].split(".")[:2])
    except (ValueError, AttributeError):
        return False
    return sys.platform.startswith("linux") and release >= PER_NAMESPACE_NPROC_KERNEL


def process_cap(level: str) -> str | None:
    """How ``--proc-limit`` is enforced at `level` here: "cgroup", "rlimit" or None."""
    if level == "none":
        return None
    if pids_cgroup_parent() is not None:
        return "cgroup"
    if level == "bwrap" and os.geteuid() != 0 and _kernel_counts_nproc_per_namespace():
        return "rlimit"
    return None


@functools.cache
def bwrap_sizes_tmpfs() -> bool:
    """Whether the installed bubblewrap has ``--size`` for a tmpfs (bubblewrap 0.5 and later)."""
    bwrap = shutil.which("bwrap")
    if bwrap is None:
        return False
    try:
        usage = subprocess.run([bwrap, "--help"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return "--size" in usage.stdout + usage.stderr


def unenforced(level: str, processes: str | None) -> list[str]:
    """One phrase per limit that `level` cannot hold here (`processes`: how --proc-limit is held,
    as `process_cap` or the sandbox found it)."""
    if level == "none":
        return ["no limit (the submission runs inside the evaluator)"]
    missing = []
    if level == "process" or not bwrap_sizes_tmpfs():
        why = "at the process level" if level == "process" else "as bubblewrap has no --size"
        missing.append(f"--disk-limit caps each file only, not their total, {why}")
    if processes is None:
        if os.geteuid() == 0:
            why = "root is exempt from RLIMIT_NPROC"
        elif level == "process":
            why = "RLIMIT_NPROC counts the submission alone only in bwrap's user namespace"
        else:
            why = "no user namespace here counts RLIMIT_NPROC for the sandbox alone"
        missing.append(f"--proc-limit: no writable pids cgroup, and {why}")
    return missing


class ProcessCap:
    """A pids cgroup of its own for one sandbox: its command starts inside it (`wrap`), every
    process and thread it starts is counted there, and `close` kills what is left and removes it.

    Raises:
        OSError: the cgroup cannot be made (the caller then runs without it).
    """

    def __init__(self, limit: int) -> None:
        parent = pids_cgroup_parent()
        if parent is None:
            raise OSError("no writable pids cgroup")
        self.limit = limit
        self.path = parent / f"{CGROUP_PREFIX}{os.getpid()}-{next(_names)}"
        self.path.mkdir()
        try:
            (self.path / "pids.max").write_text(f"{limit}\n")
        except OSError:
            self.path.rmdir()
            raise

    def wrap(self, command: list[str]) -> list[str]:
        """`command`, started from a shell that first moves itself into the cgroup, so that
        nothing of it runs outside (writing 0 to cgroup.procs moves the writer)."""
        procs = str(self.path / "cgroup.procs")
        return ["/bin/sh", "-c", 'echo 0 > "$0" && exec "$@"', procs, *command]

    def reached(self) -> bool:
        """Whether the cgroup has refused a fork or a thread (its count was at the limit)."""
        try:
            events = (self.path / "pids.events").read_text().split()
        except OSError:
            return False
        return dict(zip(events[::2], events[1::2], strict=False)).get("max", "0") != "0"

    def members(self) -> list[int]:
        try:
            return [int(p) for p in (self.path / "cgroup.procs").read_text().split()]
        except (OSError, ValueError):
            return []

    def close(self) -> None:
        """SIGKILL every process still in the cgroup and remove it (waiting a little for the
        kernel to let go of the dead)."""
        deadline = time.monotonic() + _RMDIR_WAIT_S
        while time.monotonic() < deadline:
            for pid in self.members():  # the cap bounds how many there are to kill
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
            try:
                self.path.rmdir()
                return
            except FileNotFoundError:
                return
            except OSError:
                time.sleep(0.01)
