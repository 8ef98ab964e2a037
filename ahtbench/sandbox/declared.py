"""The rule for the files a submission declares: they lie inside its own folder, or inside a
folder the operator allows (``--allow-path DIR``), after following symlinks.

A submission names the extra files it reads (``AHTBENCH_FILES``, `ahtbench.submission`); under
bwrap those become readable in its sandbox. Without this rule the submission itself would choose
what else of the machine it may read (``AHTBENCH_FILES = ["/etc/shadow"]``). Every sandbox checks
it before the submission's process starts, at every level, so that a submission evaluates (or is
refused) the same way everywhere: `evaluate`, `play`, `serve` and each Ray worker.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from ahtbench.submission import DECLARED_FILES, Submission, SubmissionError


def _inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def check_declared_files(submission: Submission, allowed: Iterable[str | Path] = ()) -> None:
    """Refuse a submission that declares a file outside its folder and the allowed folders.

    Raises:
        SubmissionError: one line naming the first such file and the rule.
    """
    folder = os.path.realpath(submission.path.parent)
    roots = [folder, *(os.path.realpath(os.path.expanduser(a)) for a in allowed)]
    for declared in submission.files:
        real = os.path.realpath(declared)
        if not any(_inside(real, root) for root in roots):
            # the entry as the submission wrote it where it lies in its folder (a symlink)
            entry = (
                os.path.relpath(declared, folder) if _inside(str(declared), folder) else declared
            )
            target = "" if real == str(declared) else f", which resolves to {real}"
            raise SubmissionError(
                f"{submission.describe()}: a submission may declare only files inside its own "
                "folder, or inside a folder the evaluator allows with --allow-path DIR; its "
                f"{DECLARED_FILES} names {entry}{target}"
            )
