"""Refreshing the bundled leaderboard: re-evaluate the reference entries and floor agents."""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ahtbench.backends import LOCAL, BackendChoice
from ahtbench.errors import UserError
from ahtbench.leaderboard.results import BUNDLED_DB, ENTRIES_DIR, RANDOM_AGENT, RANDOM_FLOOR_NAME
from ahtbench.train.entries import ENTRIES

# -- refreshing the bundled leaderboard ---------------------------------------------------------


@dataclass(frozen=True)
class RefreshPlan:
    """Which reference entries `refresh` evaluates and which it skips (files that are missing),
    and the floor agents it evaluates after them (the floor reference needs no file: every
    evaluation adds its runs)."""

    found: tuple[tuple[str, Path], ...]  # (label, agent file)
    missing: tuple[tuple[str, Path], ...] = field(default=())
    floors: tuple[tuple[str, Path], ...] = field(default=())

    @property
    def agents(self) -> tuple[tuple[str, Path], ...]:
        """(label, agent file) of everything evaluated: the found entries, then the floors."""
        return self.found + self.floors


def refresh_plan(entries_dir: Path = ENTRIES_DIR) -> RefreshPlan:
    """The six entries' agent files ``<entries_dir>/<key>.py``, found and missing, and the
    random example agent as a floor row."""
    found, missing = [], []
    for entry in ENTRIES.values():
        path = entries_dir / f"{entry.key}.py"
        (found if path.is_file() else missing).append((entry.label, path))
    floors = ((RANDOM_FLOOR_NAME, RANDOM_AGENT),) if RANDOM_AGENT.is_file() else ()
    return RefreshPlan(tuple(found), tuple(missing), floors)


def refresh(
    plan: RefreshPlan,
    db: Path = BUNDLED_DB,
    layouts: Sequence[str] | None = None,
    episodes: int | None = None,
    workers: int = 1,
    registry: str | None = None,
    references=None,
    progress=None,
    backend: BackendChoice = LOCAL,
) -> list:
    """Evaluate every found entry and floor agent of `plan` into `db` under its label (resuming
    what is stored); every evaluation adds the chef's and the floor reference's runs it lacks.

    Returns:
        the `evaluate.Evaluation` of each entry.

    Raises:
        UserError: no entry file exists.
    """
    from ahtbench import evaluate as ev

    if not plan.found:
        where = plan.missing[0][1].parent if plan.missing else ENTRIES_DIR
        raise UserError(
            f"no reference entry files in {where} (expected {', '.join(ENTRIES)} as <key>.py); "
            "train them with ahtbench train-reference"
        )
    evaluations = []
    for label, path in plan.agents:
        config = ev.EvalConfig(
            path=str(path),
            layouts=tuple(layouts) if layouts else None,
            name=label,
            db=str(db),
            workers=workers,
            backend=backend.name,
            address=backend.address,
            **({"episodes": episodes} if episodes else {}),
            **({"registry": registry} if registry else {}),
        )
        kwargs = {"references": references} if references is not None else {}
        if progress is not None:
            kwargs["progress"] = progress
        evaluations.append(ev.evaluate(config, **kwargs))
    _compact(db)
    return evaluations


def _compact(db: Path) -> None:
    """Fold the write-ahead log into the file and drop free pages, so the bundled file is one
    small file."""
    con = sqlite3.connect(db)
    try:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        con.execute("VACUUM")
    finally:
        con.close()
