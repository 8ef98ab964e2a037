"""Refreshing the bundled leaderboard: re-evaluate the reference entries, their other training
seeds and the floor agents."""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from ahtbench.backends import LOCAL, BackendChoice
from ahtbench.errors import UserError
from ahtbench.leaderboard.results import BUNDLED_DB, ENTRIES_DIR, RANDOM_AGENT, RANDOM_FLOOR_NAME
from ahtbench.overcooked.layouts import ALIASES, LAYOUTS
from ahtbench.train.entries import ENTRIES, TRAINING_SEEDS

# Training seeds 1 and 2 of an entry are evaluated with this partner only: the paper-style
# table averages them with seed 0, and the leaderboard ranks seed 0 alone.
SEED_PARTNERS = "human-proxy/*"


@dataclass(frozen=True)
class RefreshRun:
    """One evaluation of a refresh: an agent file (with --agent-seed `agent_seed`, unless None)
    under a label, on some layouts (None: the refresh's) with the held-out partners matching a
    glob."""

    label: str
    path: Path
    layouts: tuple[str, ...] | None = None
    partners: str = "*"
    agent_seed: int | None = None


@dataclass(frozen=True)
class RefreshPlan:
    """Which reference entries `refresh` evaluates and which it skips (files that are missing),
    the floor agents it evaluates after them (the floor reference needs no file: every
    evaluation adds its runs), and the entries' other training seeds (`SEED_PARTNERS` only, on
    the layouts that have their checkpoints)."""

    found: tuple[tuple[str, Path], ...]  # (label, agent file)
    missing: tuple[tuple[str, Path], ...] = field(default=())
    floors: tuple[tuple[str, Path], ...] = field(default=())
    seeds: tuple[RefreshRun, ...] = field(default=())
    trained_on: tuple[tuple[str, tuple[str, ...]], ...] = field(default=())
    """(label, layouts) of the found entries whose seed 0 is trained on some layouts only"""

    @property
    def agents(self) -> tuple[tuple[str, Path], ...]:
        """(label, agent file) of the found entries, then the floors."""
        return self.found + self.floors

    def runs(self, layouts: Sequence[str] | None = None) -> tuple[RefreshRun, ...]:
        """Every evaluation, in order: the entries and floors on `layouts` (None: all), then
        each other training seed on its layouts among `layouts`."""
        wanted = {ALIASES.get(name, name) for name in layouts or ()}
        some = dict(self.trained_on)
        runs = []
        for label, path in self.agents:
            if label not in some:
                runs.append(RefreshRun(label, path, tuple(layouts) if layouts else None))
                continue
            on = tuple(lay for lay in some[label] if not wanted or lay in wanted)
            if on:
                runs.append(RefreshRun(label, path, on))
        for seed in self.seeds:
            on = tuple(lay for lay in seed.layouts or () if not wanted or lay in wanted)
            if on:
                runs.append(replace(seed, layouts=on))
        return tuple(runs)


def refresh_plan(entries_dir: Path = ENTRIES_DIR) -> RefreshPlan:
    """The entries' agent files ``<entries_dir>/<key>.py``, found and missing (a found entry is
    evaluated on the layouts with its ``<layout>/<key>.pt``); the random example agent as a floor
    row; and, for each found entry, its training seeds k >= 1 (the same file with --agent-seed k)
    on the layouts with a ``<layout>/<key>-seed<k>.pt``."""
    found, missing, seeds, trained_on = [], [], [], []
    for entry in ENTRIES.values():
        path = entries_dir / entry.agent_file(0)
        (found if path.is_file() else missing).append((entry.label, path))
        if not path.is_file():
            continue
        ranked = entry.checkpoint_name(0)
        on = tuple(lay for lay in LAYOUTS if (entries_dir / lay / ranked).is_file())
        if on and on != tuple(LAYOUTS):  # trained on some layouts so far: evaluated there
            trained_on.append((entry.label, on))
        for k in TRAINING_SEEDS[1:]:
            checkpoint = entry.checkpoint_name(k)
            layouts = tuple(lay for lay in LAYOUTS if (entries_dir / lay / checkpoint).is_file())
            if layouts:
                seeds.append(RefreshRun(entry.seed_label(k), path, layouts, SEED_PARTNERS, k))
    floors = ((RANDOM_FLOOR_NAME, RANDOM_AGENT),) if RANDOM_AGENT.is_file() else ()
    return RefreshPlan(tuple(found), tuple(missing), floors, tuple(seeds), tuple(trained_on))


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
    """Evaluate every run of `plan` into `db` under its label (resuming what is stored); every
    evaluation adds the chef's and the floor reference's runs it lacks.

    Returns:
        the `evaluate.Evaluation` of each run.

    Raises:
        UserError: no entry file exists.
    """
    if not plan.found:
        where = plan.missing[0][1].parent if plan.missing else ENTRIES_DIR
        raise UserError(
            f"no reference entry files in {where} (expected {', '.join(ENTRIES)} as <key>.py); "
            "train them with ahtbench train-reference"
        )
    evaluations = [
        evaluate_run(run, db, episodes, workers, registry, references, progress, backend)
        for run in plan.runs(layouts)
    ]
    compact(db)
    return evaluations


def evaluate_run(
    run: RefreshRun,
    db: Path,
    episodes: int | None = None,
    workers: int = 1,
    registry: str | None = None,
    references=None,
    progress=None,
    backend: BackendChoice = LOCAL,
):
    """One run of a refresh (see `refresh`): its `evaluate.Evaluation`."""
    from ahtbench import evaluate as ev

    config = ev.EvalConfig(
        path=str(run.path),
        layouts=run.layouts,
        partners=run.partners,
        name=run.label,
        agent_seed=run.agent_seed,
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
    return ev.evaluate(config, **kwargs)


def compact(db: Path) -> None:
    """Fold the write-ahead log into the file and drop free pages, so the bundled file is one
    small file."""
    con = sqlite3.connect(db)
    try:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        con.execute("VACUUM")
    finally:
        con.close()
