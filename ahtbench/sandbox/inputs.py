"""The files a submission opens while it loads (checkpoints, helper modules): its fingerprint.

An audit hook, active only during loads, sees every ``open``; what counts are regular files
outside Python, its packages' metadata, the system and ahtbench itself, and outside the
submission's working directory (what it wrote there itself). The same files count at every
isolation level, so a submission keeps its identity in the results store whichever level ran.
"""

from __future__ import annotations

import os
import sys
import sysconfig
from pathlib import Path

_METADATA = (".dist-info", ".egg-info")


class InputRecorder:
    """Audit hook collecting the paths opened while `active`; `user_files()` filters them.

    Args:
        workdir: the submission's working directory (skipped unless inside `keep`: under bwrap it
            is /tmp, where the submission's own folder may be bound).
        keep: its own folder and the files it declares.
    """

    def __init__(self, workdir: str, keep: tuple[str, ...] = ()) -> None:
        self.active = False
        self.paths: set[str] = set()
        self.workdir = os.path.realpath(workdir) + os.sep
        self.keep = tuple(os.path.realpath(k) for k in keep)

    def __call__(self, event: str, args: tuple) -> None:
        if self.active and event == "open" and isinstance(args[0], str | bytes | os.PathLike):
            self.paths.add(os.fsdecode(args[0]))

    def _kept(self, real: str) -> bool:
        return any(real == k or real.startswith(k + os.sep) for k in self.keep)

    def user_files(self) -> list[str]:
        """Opened regular files outside Python, site-packages, ahtbench and the working
        directory (sorted absolute paths)."""
        skip = {
            sys.prefix,
            sys.base_prefix,
            sys.exec_prefix,
            str(Path(__file__).parents[1]),  # ahtbench itself
            *sysconfig.get_paths().values(),
            "/proc",
            "/dev",
            "/sys",
            "/usr/lib",
            "/usr/share",
            "/etc",
        }
        skip = {os.path.realpath(s) + os.sep for s in skip if s}
        main_script = os.path.realpath(sys.argv[0]) if sys.argv and sys.argv[0] else None
        out = set()
        for p in self.paths:
            real = os.path.realpath(p)
            # the running program's own script (an evaluator's, at the none level)
            if not os.path.isfile(real) or "__pycache__" in real or real == main_script:
                continue
            if any(part.endswith(_METADATA) for part in Path(real).parts):
                continue
            if any(real.startswith(s) for s in skip):
                continue
            if self._kept(real) or not real.startswith(self.workdir):
                out.add(real)
        return sorted(out)


_SHARED: InputRecorder | None = None


def shared_recorder() -> InputRecorder:
    """One recorder for this process (audit hooks cannot be removed): the ``none`` level's."""
    global _SHARED
    if _SHARED is None:
        _SHARED = InputRecorder(os.getcwd())
        sys.addaudithook(_SHARED)
    return _SHARED
