"""Files shipped to workers that may not see this machine's disk: a submission and what it loads.

A `FileBundle` holds the bytes of some files with their paths relative to the files' common
directory, so a submission that opens its checkpoint relative to its own `__file__` finds it
in the copy too. A worker writes a bundle once per machine, under a directory named by the
bundle's digest, and maps the driver's paths onto the copy with `local_path`.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

SHIPPED_DIR_ENV = "AHTBENCH_SHIPPED"


def shipped_root() -> Path:
    """Where workers write bundles: $AHTBENCH_SHIPPED, else <tmp>/ahtbench-shipped."""
    return Path(os.environ.get(SHIPPED_DIR_ENV) or Path(tempfile.gettempdir()) / "ahtbench-shipped")


@dataclass(frozen=True)
class FileBundle:
    """Files by their path relative to `origin` (the driver's common directory of them all).

    Attributes:
        origin: absolute directory on the driver that the relative paths start from.
        files: (relative path, content) pairs, sorted by path.
        digest: sha256 over paths and contents; names the copy on a worker.
    """

    origin: str
    files: tuple[tuple[str, bytes], ...]
    digest: str

    @classmethod
    def of(cls, paths) -> FileBundle:
        """A bundle of these files (duplicates and directories are dropped)."""
        real = sorted({os.path.realpath(p) for p in paths if os.path.isfile(p)})
        if not real:
            return cls("/", (), hashlib.sha256().hexdigest())
        origin = os.path.commonpath([os.path.dirname(p) for p in real])
        files = tuple((os.path.relpath(p, origin), Path(p).read_bytes()) for p in real)
        h = hashlib.sha256()
        for rel, data in files:
            h.update(rel.encode() + b"\0" + hashlib.sha256(data).digest())
        return cls(origin, files, h.hexdigest())

    def materialize(self, root: Path | None = None) -> Path:
        """Write the files under `root/<digest>/` (once: a finished copy is reused) and return
        that directory. Safe when several workers on one machine do it at once."""
        root = root or shipped_root()
        target = root / self.digest
        if target.is_dir():
            return target
        root.mkdir(parents=True, exist_ok=True)
        scratch = Path(tempfile.mkdtemp(prefix=f".{self.digest[:12]}-", dir=root))
        try:
            for rel, data in self.files:
                path = scratch / rel
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(data)
            try:
                scratch.rename(target)
            except OSError:  # another worker finished first: its copy has the same bytes
                if not target.is_dir():
                    raise
        finally:
            if scratch.exists():
                shutil.rmtree(scratch, ignore_errors=True)
        return target

    def local_path(self, driver_path: str | os.PathLike, copy: Path) -> Path:
        """Where the file the driver calls `driver_path` lies in the copy at `copy`."""
        rel = os.path.relpath(os.path.realpath(driver_path), self.origin)
        if rel.startswith(os.pardir):
            raise ValueError(f"{driver_path} is not in this bundle (rooted at {self.origin})")
        return copy / rel
