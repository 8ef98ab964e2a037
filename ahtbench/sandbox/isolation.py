"""Isolation levels, none < process < bwrap, and the bubblewrap command line of the strongest.

* ``none``: the submission runs inside the evaluator process (no limits are enforced, its prints
  show); for debugging your own code only.
* ``process``: its own process and process group in a fresh temporary working directory, with the
  limits of `Limits`; it has your user's rights over files and the network.
* ``bwrap``: the same process inside bubblewrap (Linux, ``bwrap`` on PATH): a read-only view of
  only the Python environment, ahtbench itself, the submission's own folder and the files it
  declares (inside that folder, `ahtbench.sandbox.declared`); one private tmpfs of --disk-limit
  MiB as working directory, $HOME and /tmp; a read-only /dev; no network; a new PID namespace
  (it cannot see or signal the evaluator, and everything it starts dies with it); no capabilities;
  only the environment variables Python, numpy and torch read (`KEPT_ENVIRONMENT`).

A submission declares extra files it reads with a module-level literal in its agent file,
``AHTBENCH_FILES = ["../weights/policy.pt"]`` (paths relative to the agent file's folder; each
must lie inside it or a folder allowed with --allow-path, `ahtbench.sandbox.declared`), read
without running the file (`ahtbench.submission.declared_files`).
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

from ahtbench.errors import UserError
from ahtbench.sandbox import caps

LEVELS = ("none", "process", "bwrap")
AUTO = "auto"
WORKDIR = "/tmp"  # the sandbox's tmpfs, its working directory and $HOME
_INSTALL_HINT = "install bubblewrap (Debian/Ubuntu: apt-get install bubblewrap)"


@functools.cache
def bwrap_problem() -> str | None:
    """Why bubblewrap cannot run sandboxes here, or None where it can (tried once per process)."""
    if not sys.platform.startswith("linux"):
        return f"bubblewrap needs Linux (this is {sys.platform})"
    bwrap = shutil.which("bwrap")
    if bwrap is None:
        return f"bubblewrap (bwrap) is not installed; {_INSTALL_HINT}"
    try:  # a container may refuse the namespaces bwrap needs
        probe = subprocess.run(
            [bwrap, *_namespace_options(), "--ro-bind", "/", "/", "true"],
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError) as err:
        return f"bwrap does not run here: {err}"
    if probe.returncode != 0:
        detail = " ".join(probe.stderr.split())[:200] or f"exit code {probe.returncode}"
        return f"bwrap does not run here ({detail})"
    return None


def resolve(requested: str) -> tuple[str, str | None]:
    """(the level that will run, a one-line warning or None) for a requested level or "auto".

    Raises:
        UserError: an unknown level, or "bwrap" where bubblewrap cannot run.
    """
    if requested == AUTO:
        problem = bwrap_problem()
        if problem is None:
            return "bwrap", None
        return "process", (
            f"{problem}; submissions run with --isolation process, which does not keep them "
            "from your files or the network"
        )
    if requested not in LEVELS:
        raise UserError(
            f"--isolation {requested!r} is not a level; choose one of {', '.join(LEVELS)} "
            f"(or {AUTO}: bwrap where it works, else process)"
        )
    if requested == "bwrap" and (problem := bwrap_problem()) is not None:
        raise UserError(f"--isolation bwrap: {problem}; or choose --isolation process")
    return requested, None


# Environment variables a bwrap sandbox keeps (by prefix): what Python, numpy and torch read.
# The others (tokens, keys, credentials) stay with the evaluator.
KEPT_ENVIRONMENT = (
    "PATH",
    "LANG",
    "LC_",
    "TZ",
    "PYTHON",
    "OMP_",
    "MKL_",
    "OPENBLAS_",
    "TORCH",
    "CUDA",
    "AHTBENCH_",
)


def sandbox_environment(env: dict[str, str]) -> dict[str, str]:
    """The part of `env` that a bwrap sandbox gets (see KEPT_ENVIRONMENT)."""
    return {k: v for k, v in env.items() if k.startswith(KEPT_ENVIRONMENT)}


def native_cache() -> Path:
    """Where ahtbench keeps its compiled C paths (`ahtbench.native`)."""
    from ahtbench.native import cache_dir

    return cache_dir()


def _namespace_options() -> list[str]:
    return [
        "--unshare-all",  # network, PID, IPC, UTS, user and cgroup namespaces
        "--die-with-parent",
        "--new-session",  # its own session: no terminal to push keystrokes into
        "--cap-drop",
        "ALL",
    ]


def readable_paths(package_root: Path, submission_folder: Path, declared: tuple[Path, ...]):
    """The host paths a bwrap sandbox binds read-only, parents before children."""
    python = {
        sys.prefix,
        sys.base_prefix,
        sys.exec_prefix,
        sys.base_exec_prefix,
        *sysconfig.get_paths().values(),
        os.path.dirname(os.path.realpath(sys.executable)),
    }
    paths = {"/usr", *python, str(package_root / "ahtbench"), str(submission_folder)}
    paths.update(str(p) for p in declared)
    paths.add(str(native_cache()))  # ahtbench's compiled C paths, read-only
    real = {os.path.realpath(p) for p in paths if p} | {os.path.abspath(p) for p in paths if p}
    existing = sorted((p for p in real if os.path.exists(p)), key=lambda p: (p.count(os.sep), p))
    kept: list[str] = []
    for path in existing:  # a path inside one already bound is already visible
        if not any(path == k or path.startswith(k.rstrip(os.sep) + os.sep) for k in kept):
            kept.append(path)
    return kept


def check_folder(submission_folder: Path) -> None:
    """Raise UserError for a folder that bwrap cannot bind beside the sandbox's /tmp."""
    folder = os.path.realpath(submission_folder)
    if folder in ("/", WORKDIR) or WORKDIR.startswith(folder + os.sep):
        raise UserError(
            f"--isolation bwrap cannot show the folder {folder} to the submission without "
            "hiding its private /tmp; move the agent file into a folder of its own"
        )


def bwrap_prefix(
    package_root: Path,
    submission_folder: Path,
    declared: tuple[Path, ...],
    disk_mb: int,
    info_fd: int,
) -> list[str]:
    """The ``bwrap ...`` arguments that go before the submission process's own command line.

    Args:
        disk_mb: the size of the one tmpfs that is its /tmp, $HOME and working directory (where
            bubblewrap has ``--size``; `ahtbench.sandbox.caps`).
    """
    check_folder(submission_folder)
    args = [shutil.which("bwrap") or "bwrap", *_namespace_options()]
    sized = caps.bwrap_sizes_tmpfs()
    args += [*(["--size", str(disk_mb << 20)] if sized else []), "--tmpfs", WORKDIR]
    for link in ("bin", "lib", "lib32", "lib64", "sbin"):  # merged-/usr systems link these
        target = Path("/") / link
        if target.is_symlink():
            args += ["--symlink", os.readlink(target), str(target)]
        elif target.is_dir():
            args += ["--ro-bind", str(target), str(target)]
    if os.path.exists("/etc/ld.so.cache"):
        args += ["--ro-bind", "/etc/ld.so.cache", "/etc/ld.so.cache"]
    for path in readable_paths(package_root, submission_folder, declared):
        args += ["--ro-bind", path, path]
    # bwrap's /dev is a tmpfs the submission could fill (/dev/shm, or /dev itself) without a
    # limit: it becomes read-only, with a small sized tmpfs as /dev/shm where --size exists.
    args += ["--dev", "/dev"]
    if sized:
        args += ["--size", str(min(caps.SHM_MB, disk_mb) << 20), "--tmpfs", "/dev/shm"]
    args += ["--remount-ro", "/dev", "--proc", "/proc", "--chdir", WORKDIR]
    args += ["--setenv", "HOME", WORKDIR, "--setenv", "TMPDIR", WORKDIR, "--setenv", "PWD", WORKDIR]
    args += ["--info-fd", str(info_fd)]
    return args
