"""`bench ... --against REV`: time another revision's code in the same run as ours, on this machine
and with this Python, the two sides interleaved, so that their ratio is fair on a loaded machine.

REV's tracked files are extracted once (`git archive`) into the cache, under
``bench-worktrees/<sha>``. Each side runs the same ``ahtbench bench KIND`` command as a fresh
subprocess of the same interpreter with ``PYTHONPATH`` set to its own tree, so REV's code is
imported, not ours (whatever the environment's editable install points at), and both sides pay
the same start-up. Rounds alternate the order (ours first, then REV first, ...), so a load that
drifts during the run weighs on both sides alike.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ahtbench import native
from ahtbench.errors import UserError

WORKTREES = "bench-worktrees"
OURS = "ours"

# The figures each kind compares: (dotted key into the command's --json figures, label).
METRICS: dict[str, tuple[tuple[str, str], ...]] = {
    "train": (
        ("env_steps_per_s", "env steps/s"),
        ("seconds", "training seconds"),
        ("final_return", "last mean return"),
    ),
    "evaluate": (
        ("first.env_steps_per_s", "env steps/s, first evaluation"),
        ("stored.env_steps_per_s", "env steps/s, references stored"),
        ("first.wall_s", "wall s, first evaluation"),
        ("stored.wall_s", "wall s, references stored"),
    ),
}
# The options that belong to the comparison itself, never passed on to either side.
OWN_OPTIONS = {"help", "json", "against", "rounds"}


@dataclass(frozen=True)
class Side:
    """One side of a comparison: its label in the table and the tree that goes on PYTHONPATH."""

    label: str
    root: Path


def repo_root() -> Path:
    """The checkout our own code is imported from."""
    return Path(__file__).resolve().parents[2]


def _git(repo: Path, *args: str) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    except FileNotFoundError:
        raise UserError("--against needs git, which is not installed here") from None


def resolve(rev: str, repo: Path) -> str:
    """The full sha of revision `rev` of the checkout `repo`.

    Raises:
        UserError: `repo` is not a git checkout, or it has no revision `rev`.
    """
    if _git(repo, "rev-parse", "--git-dir").returncode != 0:
        raise UserError(f"--against needs a git checkout, and {repo} is not one")
    found = _git(repo, "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    if found.returncode != 0:
        raise UserError(f"--against {rev}: no such revision in {repo}")
    return found.stdout.strip()


def checkout(sha: str, repo: Path) -> Path:
    """A tree of revision `sha`'s files under the cache (extracted once, then reused)."""
    path = native.cache_dir() / WORKTREES / sha
    if (path / "ahtbench").is_dir():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    # Extract beside the target and rename, so that a half-written tree is never reused.
    tmp = Path(tempfile.mkdtemp(prefix=f".{sha[:10]}-", dir=path.parent))
    try:
        archive = subprocess.Popen(
            ["git", "-C", str(repo), "archive", "--format=tar", sha],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
        )
        with tarfile.open(fileobj=archive.stdout, mode="r|") as tar:
            tar.extractall(tmp, filter="data")
        if archive.wait() != 0:
            raise UserError(f"git archive {sha} failed in {repo}")
        try:
            tmp.rename(path)
        except OSError:  # another run extracted it meanwhile
            if not (path / "ahtbench").is_dir():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def _environment(side: Side) -> dict[str, str]:
    return os.environ | {"PYTHONPATH": str(side.root)}


def _ahtbench(side: Side, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ahtbench", *args],
        capture_output=True,
        text=True,
        env=_environment(side),
        cwd=side.root,
    )


def _check_imports_its_own_tree(side: Side) -> None:
    found = subprocess.run(
        [sys.executable, "-c", "import ahtbench; print(ahtbench.__file__)"],
        capture_output=True,
        text=True,
        env=_environment(side),
        cwd=side.root,
    )
    imported = Path(found.stdout.strip() or ".").resolve()
    if found.returncode != 0 or side.root.resolve() not in imported.parents:
        raise UserError(
            f"{side.label}: python imported ahtbench from {imported} instead of {side.root}"
        )


def accepted_options(side: Side, kind: str) -> set[str]:
    """The long options that `side`'s ``ahtbench bench KIND`` takes (from its --help).

    Raises:
        UserError: that revision has no ``bench KIND``.
    """
    shown = _ahtbench(side, "bench", kind, "--help")
    if shown.returncode != 0:
        raise UserError(f"{side.label} has no `ahtbench bench {kind}` to compare with")
    return set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", shown.stdout))


def given_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[str]:
    """The options of `args` that differ from `parser`'s defaults, as command-line words (the
    comparison's own options left out): what both sides are run with."""
    words = []
    for action in parser._actions:
        if not action.option_strings or action.dest in OWN_OPTIONS:
            continue
        value = getattr(args, action.dest, action.default)
        if value == action.default:
            continue
        option = max(action.option_strings, key=len)
        if isinstance(action, argparse._StoreTrueAction):
            words.append(option)
        elif isinstance(action, argparse._AppendAction):
            for item in value:
                words += [option, str(item)]
        else:
            words += [option, str(value)]
    return words


def _value(figures: dict, key: str):
    for part in key.split("."):
        figures = figures.get(part) if isinstance(figures, dict) else None
    return figures


def _run(side: Side, kind: str, options: Sequence[str], out: Path) -> dict:
    done = _ahtbench(side, "bench", kind, *options, "--json", str(out))
    if done.returncode != 0 or not out.is_file():
        lines = (done.stderr or done.stdout).strip().splitlines() or ["no output"]
        raise UserError(f"bench {kind} of {side.label} failed: {lines[-1].strip()}")
    return json.loads(out.read_text())


def compare(
    kind: str,
    options: Sequence[str],
    rev: str,
    rounds: int = 2,
    repo: Path | None = None,
    progress: Callable[[str], None] = lambda message: None,
) -> dict:
    """Run ``ahtbench bench KIND *options`` with our code and with revision `rev`'s, `rounds`
    times each, interleaved.

    Returns:
        The comparison: the revision and its sha, the order the runs took, each side's figures
        per round, and per metric (`METRICS`) each side's median over the rounds and their ratio
        (ours / theirs), with the ratio of each round too.

    Raises:
        UserError: no such revision, no git checkout, a revision without this command or one of
            the options given, or a run that failed.
    """
    repo = repo_root() if repo is None else repo
    sha = resolve(rev, repo)
    progress(f"extracting {rev} ({sha[:10]}) into the cache")
    theirs = Side(rev if rev != sha else sha[:10], checkout(sha, repo))
    ours = Side(OURS, repo)
    for side in (ours, theirs):
        _check_imports_its_own_tree(side)
    accepted = accepted_options(theirs, kind)
    missing = [w for w in options if w.startswith("--") and w not in accepted]
    if missing:
        raise UserError(
            f"{theirs.label}'s `bench {kind}` has no {', '.join(missing)}; leave it out to compare"
        )
    figures: dict[str, list[dict]] = {OURS: [], "theirs": []}
    order = []
    with tempfile.TemporaryDirectory(prefix="ahtbench-against-") as tmp:
        for r in range(rounds):
            pair = [(OURS, ours), ("theirs", theirs)]
            for key, side in pair if r % 2 == 0 else pair[::-1]:
                progress(f"round {r + 1}/{rounds}: bench {kind} with {side.label}'s code")
                figures[key].append(_run(side, kind, options, Path(tmp) / f"{key}-{r}.json"))
                order.append(side.label)
    summary = {}
    for key, label in METRICS[kind]:
        mine = [_value(f, key) for f in figures[OURS]]
        other = [_value(f, key) for f in figures["theirs"]]
        if any(not isinstance(v, int | float) for v in mine + other):
            continue  # a figure one side does not report
        ours_median, theirs_median = statistics.median(mine), statistics.median(other)
        summary[key] = {
            "label": label,
            OURS: ours_median,
            "theirs": theirs_median,
            "ratio": ours_median / theirs_median if theirs_median else None,
            "ratio_per_round": [a / b if b else None for a, b in zip(mine, other, strict=True)],
        }
    return {
        "kind": kind,
        "against": rev,
        "sha": sha,
        "options": list(options),
        "rounds": rounds,
        "order": order,
        "summary": summary,
        OURS: figures[OURS],
        "theirs": figures["theirs"],
    }
