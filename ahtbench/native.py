"""C fast paths: a C file beside a module is compiled with the system C compiler at first use,
cached, and loaded with ctypes (which releases the GIL while a call runs).

Where there is no compiler, or it fails, `load` returns None and the caller runs its numpy or
torch code, which computes the same (the tests compare the two); `status` says which runs. The
cache lives in $AHTBENCH_CACHE, else $XDG_CACHE_HOME/ahtbench, else ~/.cache/ahtbench; its key
covers the source and the files it includes from beside it, the compiler, its flags and the
CPU (the build targets the CPU it runs on).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import re
import subprocess
import tempfile
from pathlib import Path

FLAGS = (
    "-O3",
    "-march=native",
    # Where a virtual machine hides the CPU model, GCC tunes for the oldest CPU of its kind,
    # which on x86 means loops 4 floats wide and unaligned 8-float stores split in two (that a
    # following load of the same place must wait for); generic tuning does neither.
    "-mtune=generic",
    "-fno-strict-aliasing",
    "-fno-math-errno",
    "-std=gnu11",
    "-shared",
    "-fPIC",
)

_failures: dict[Path, str] = {}


def cache_dir() -> Path:
    """Where ahtbench keeps what it rebuilds: $AHTBENCH_CACHE, else $XDG_CACHE_HOME/ahtbench, else
    ~/.cache/ahtbench (outside any work tree, so it outlives a fresh checkout)."""
    if os.environ.get("AHTBENCH_CACHE"):
        return Path(os.environ["AHTBENCH_CACHE"])
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "ahtbench"


def _cpu() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        lines = []
    keep = [ln for ln in lines if ln.split(":")[0].strip() in ("model name", "flags")]
    return platform.machine() + "\n" + "\n".join(dict.fromkeys(keep))


_INCLUDE = re.compile(rb'^\s*#\s*include\s+"([^"]+)"', re.MULTILINE)


def _local_includes(source: Path) -> list[Path]:
    """The files `source` includes with #include "..." (beside it), and theirs, in order: the
    cache key covers them, so that editing one rebuilds."""
    found: list[Path] = []
    pending = [source]
    while pending:
        for name in _INCLUDE.findall(pending.pop(0).read_bytes()):
            path = source.parent / name.decode()
            if path.is_file() and path not in found:
                found.append(path)
                pending.append(path)
    return found


@functools.cache
def load(source: Path) -> ctypes.CDLL | None:
    """The compiled library of the C file `source`, or None where it cannot be built."""
    compiler = os.environ.get("CC", "cc")
    key = hashlib.sha256(
        b"\0".join([source.read_bytes(), compiler.encode(), *map(str.encode, FLAGS)])
    )
    for header in _local_includes(source):
        key.update(b"\0" + header.name.encode() + b"\0" + header.read_bytes())
    key.update(_cpu().encode())
    path = cache_dir() / f"{source.stem}-{key.hexdigest()[:16]}.so"
    try:
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            # Build beside the target and rename: concurrent first uses never see half a file.
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=path.parent)
            os.close(fd)
            try:
                subprocess.run(
                    [compiler, *FLAGS, "-o", tmp, str(source), "-lm", "-pthread"],
                    check=True,
                    capture_output=True,
                    text=True,
                    timeout=120,
                )
                os.replace(tmp, path)
            finally:
                Path(tmp).unlink(missing_ok=True)
        return ctypes.CDLL(str(path))
    except (OSError, subprocess.SubprocessError) as err:
        detail = getattr(err, "stderr", "") or str(err)
        _failures[source] = f"{compiler} could not build {source.name}: {detail.strip()[:300]}"
        return None


def status(source: Path, fallback: str) -> str:
    """'c' where `source`'s library runs, else `fallback` and why."""
    return "c" if load(source) is not None else f"{fallback} ({_failures.get(source, '')})"


def pointer(x):
    """A ctypes argument for the data of the C-contiguous numpy array x: `x.ctypes.data` costs
    about 3 us a call, this a quarter of that (read-only arrays take the slow way)."""
    if x.nbytes == 0:  # from_buffer refuses empty buffers; C reads nothing there
        return ctypes.c_void_p()
    if x.flags.writeable:
        return ctypes.byref(ctypes.c_char.from_buffer(x))
    return ctypes.c_void_p(x.ctypes.data)
