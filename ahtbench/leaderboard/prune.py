"""Deleting what no table can show: submissions superseded by a newer one of the same name.

The leaderboard shows, per name and (ahtbench version, partner-set version), the newest
submission with finished runs, and per train-fit name and (layout, partner) the newest
train-fit run (`results.load_results`). Everything older is dead weight once a reference entry
is retrained: its rows stay in the file, hidden. `prune` deletes exactly those rows, so that
every view of every version reads the same before and after, and then VACUUMs the file.

Kept whatever their age: other versions' newest rows, submissions holding games with people
(they join their agent's row, never superseded), submissions without finished runs, and any
submission an evaluation holds a live claim on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from ahtbench.evaluate.train_fit import TRAIN_FIT_KIND
from ahtbench.store import Store, StoreError
from ahtbench.store.claims import Claimant, claimed_submissions
from ahtbench.store.connection import busy_timeout_s, retry_busy
from ahtbench.web.records import HUMAN_CATEGORIES


@dataclass(frozen=True)
class PruneReport:
    """What `prune` deleted (or, with ``dry_run``, would delete)."""

    path: Path
    submissions: tuple[str, ...]  # "<id> <name>" of each pruned submission
    runs: int
    size_before: int
    size_after: int
    dry_run: bool


def _superseded(db) -> list[tuple[int, str]]:
    """(id, name) of every submission that no view shows, oldest first."""
    subs = db.execute(
        "SELECT id, name, kind, ahtbench_version, partner_set_version FROM submissions "
        "ORDER BY created, id"
    ).fetchall()
    human = set(HUMAN_CATEGORIES)
    done: dict[int, set[tuple[str, str]]] = {}
    with_people: set[int] = set()
    for sid, category, layout, partner in db.execute(
        "SELECT submission_id, category, layout, partner_id FROM runs WHERE status = 'done'"
    ):
        if category in human:
            with_people.add(sid)
        else:
            done.setdefault(sid, set()).add((layout, partner))
    claimed = claimed_submissions(db, Claimant.current())
    out = []
    newer: dict[tuple, set] = {}  # group -> what a newer submission of it already shows
    for sid, name, kind, *versions in reversed(subs):
        shows = done.get(sid, set())
        if kind == TRAIN_FIT_KIND:
            # Train-fit runs are read per (layout, partner), the newest of each, any version.
            group, covered = newer.setdefault((TRAIN_FIT_KIND, name), set()), shows
        else:
            group = newer.setdefault((name, *versions), set())
            covered = {"shown"} if shows else set()
        if covered and covered <= group and sid not in with_people and sid not in claimed:
            out.append((sid, name))
        group |= covered
    return sorted(out)


def prune(path: str | Path, dry_run: bool = False) -> PruneReport:
    """Delete the submissions of a results file that no table shows (see the module
    docstring), their runs, episodes and expired claims, in one transaction; then VACUUM.

    Raises:
        StoreError: the file is missing, damaged, or locked past the timeout.
    """
    path = Path(path)
    if not path.is_file():  # a writable Store would create it
        raise StoreError(f"results file {path} does not exist; pass another --db")
    size_before = path.stat().st_size
    with Store(path, readonly=dry_run) as store:
        if dry_run:
            with store.snapshot():
                pruned = _superseded(store.db)
                runs = _count_runs(store.db, [sid for sid, _ in pruned])
        else:
            with store.write() as db:
                pruned = _superseded(db)
                ids = [sid for sid, _ in pruned]
                runs = _count_runs(db, ids)
                for table, column in (("claims", "submission_id"), ("runs", "submission_id")):
                    db.executemany(f"DELETE FROM {table} WHERE {column} = ?", [(i,) for i in ids])
                db.executemany("DELETE FROM submissions WHERE id = ?", [(i,) for i in ids])
            if pruned:
                # The deleted pages go back to the file system (VACUUM), and out of the WAL.
                deadline = time.monotonic() + busy_timeout_s()
                retry_busy(lambda: store.db.execute("VACUUM"), deadline)
                store.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return PruneReport(
        path=path,
        submissions=tuple(f"{sid} {name}" for sid, name in pruned),
        runs=runs,
        size_before=size_before,
        size_after=path.stat().st_size,
        dry_run=dry_run,
    )


def _count_runs(db, ids: list[int]) -> int:
    return sum(
        db.execute("SELECT COUNT(*) FROM runs WHERE submission_id = ?", (i,)).fetchone()[0]
        for i in ids
    )
