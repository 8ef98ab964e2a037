"""Looking after a results file: an integrity check with counts, and a consistent backup copy."""

from __future__ import annotations

import os
import random
import sqlite3
from dataclasses import dataclass
from pathlib import Path

from ahtbench.store.connection import store_error
from ahtbench.store.results import Store
from ahtbench.store.schema import StoreError


@dataclass(frozen=True)
class StoreReport:
    """What `check` found. `problems` is empty for a healthy file."""

    path: Path
    schema_version: int
    size_bytes: int
    submissions: int
    references: int
    runs_done: int
    runs_failed: int
    episodes: int
    claims: int
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems


def _count(db: sqlite3.Connection, query: str) -> int:
    try:
        return db.execute(query).fetchone()[0]
    except sqlite3.OperationalError:  # a table that this file's version lacks
        return 0


def check(path: str | Path) -> StoreReport:
    """Run SQLite's integrity and foreign-key checks on a results file and count its rows.

    Opens the file read-only and never migrates it, so it can look at any file.

    Raises:
        StoreError: the file is missing, not a database, or locked past the timeout.
    """
    with Store(path, readonly=True) as store, store.snapshot():
        db = store.db
        problems = [row[0] for row in db.execute("PRAGMA integrity_check").fetchall()]
        problems = [p for p in problems if p != "ok"]
        orphans = db.execute("PRAGMA foreign_key_check").fetchall()
        if orphans:
            problems.append(f"{len(orphans)} rows refer to rows that do not exist")
        return StoreReport(
            path=Path(path),
            schema_version=store.file_version,
            size_bytes=Path(path).stat().st_size,
            submissions=_count(db, "SELECT COUNT(*) FROM submissions"),
            references=_count(db, "SELECT COUNT(*) FROM submissions WHERE is_reference = 1"),
            runs_done=_count(db, "SELECT COUNT(*) FROM runs WHERE status = 'done'"),
            runs_failed=_count(db, "SELECT COUNT(*) FROM runs WHERE status = 'failed'"),
            episodes=_count(
                db,
                "SELECT COALESCE(SUM(r.episodes), 0) FROM run_episodes e "
                "JOIN runs r ON e.run_id = r.id",
            ),
            claims=_count(db, "SELECT COUNT(*) FROM claims"),
            problems=tuple(problems),
        )


def backup(source: str | Path, out: str | Path) -> StoreReport:
    """Copy a results file through SQLite's backup API: a consistent snapshot even while other
    processes write to it. The copy is written beside `out` and renamed into place once
    complete and checked, so `out` is never a half copy; an existing `out` is refused.

    Returns:
        `check` of the copy.

    Raises:
        StoreError: `out` exists, or either file cannot be used.
    """
    source, out = Path(source), Path(out)
    if out.exists():
        raise StoreError(f"{out} already exists; pass a new file name to back up to")
    if not out.parent.is_dir():
        raise StoreError(f"the directory of {out} does not exist; create it first")
    tmp = out.with_name(f".{out.name}.{os.getpid()}.{random.getrandbits(32):08x}.partial")
    try:
        with Store(source, readonly=True) as store:
            target = sqlite3.connect(tmp)
            try:
                store.db.backup(target)
            except sqlite3.Error as err:
                raise store_error(err, source) from None
            finally:
                target.close()
        report = check(tmp)
        if not report.ok:
            raise StoreError(f"the copy of {source} failed its check: {report.problems[0]}")
        try:
            os.link(tmp, out)  # never replaces a file that appeared meanwhile
        except FileExistsError:
            raise StoreError(f"{out} already exists; pass a new file name") from None
        except OSError:
            os.replace(tmp, out)
    finally:
        for suffix in ("", "-wal", "-shm", "-journal"):
            Path(f"{tmp}{suffix}").unlink(missing_ok=True)
    return check(out)
