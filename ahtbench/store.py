"""The results store: one SQLite file (WAL) of submissions, their runs, and every episode's result.

A run is one (submission, partner, layout, seat, seed, episodes) batch. It is written in one
transaction when it finishes, so a crash (even kill -9) loses at most the runs in flight, and
rerunning the same evaluation skips the finished ones. The schema version is SQLite's
``PRAGMA user_version``; `MIGRATIONS` upgrades older files in place, one version at a time.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ahtbench.errors import UserError
from ahtbench.overcooked.engine import DELIVERY_REWARD

if TYPE_CHECKING:
    import pandas as pd

SCHEMA_VERSION = 2

# MIGRATIONS[v] turns a version v - 1 file into version v (0 = empty file).
MIGRATIONS: dict[int, str] = {
    1: """
    CREATE TABLE submissions (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        kind TEXT NOT NULL,                -- python, checkpoint, reference
        path TEXT NOT NULL,
        sha256 TEXT NOT NULL,              -- of the agent file (checkpoint: .pt + manifest)
        fingerprint TEXT NOT NULL,         -- sha256 over sha256 and every input file it loaded
        inputs TEXT NOT NULL,              -- JSON {path: sha256} of the files it loaded
        is_reference INTEGER NOT NULL DEFAULT 0,
        ahtbench_version TEXT NOT NULL,
        partner_set_version TEXT NOT NULL,
        created TEXT NOT NULL,
        UNIQUE (name, fingerprint, ahtbench_version, partner_set_version)
    );
    CREATE TABLE runs (
        id INTEGER PRIMARY KEY,
        submission_id INTEGER NOT NULL REFERENCES submissions(id),
        partner_id TEXT NOT NULL,
        category TEXT NOT NULL,
        layout TEXT NOT NULL,
        seat INTEGER NOT NULL CHECK (seat IN (0, 1)),
        seed INTEGER NOT NULL,
        episodes INTEGER NOT NULL CHECK (episodes > 0),
        status TEXT NOT NULL CHECK (status IN ('done', 'failed')),
        error TEXT,
        started TEXT NOT NULL,
        finished TEXT NOT NULL,
        wall_s REAL NOT NULL,              -- the whole run
        submission_s REAL NOT NULL,        -- inside the submission's reset and act calls
        UNIQUE (submission_id, partner_id, layout, seat, seed, episodes)
    );
    CREATE TABLE episodes (
        run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
        episode INTEGER NOT NULL,
        return REAL NOT NULL,              -- sparse team return (20 per soup)
        soups INTEGER NOT NULL,
        shaped REAL NOT NULL,              -- the submission's shaped return
        partner_shaped REAL NOT NULL,
        PRIMARY KEY (run_id, episode)
    );
    """,
    # Episodes keyed by their primary key alone (no hidden rowid and second index): half the
    # bytes per episode, which keeps the bundled leaderboard file small.
    2: """
    CREATE TABLE episodes_v2 (
        run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
        episode INTEGER NOT NULL,
        return REAL NOT NULL,
        soups INTEGER NOT NULL,
        shaped REAL NOT NULL,
        partner_shaped REAL NOT NULL,
        PRIMARY KEY (run_id, episode)
    ) WITHOUT ROWID;
    INSERT INTO episodes_v2 SELECT run_id, episode, return, soups, shaped, partner_shaped
        FROM episodes;
    DROP TABLE episodes;
    ALTER TABLE episodes_v2 RENAME TO episodes;
    """,
}


class StoreError(UserError):
    """A results file that this version of ahtbench cannot use."""


@dataclass(frozen=True)
class SubmissionRecord:
    """What identifies a submission's results: same fields, same row, so reruns resume."""

    name: str
    kind: str
    path: str
    sha256: str
    inputs: dict[str, str]
    ahtbench_version: str
    partner_set_version: str
    is_reference: bool = False

    @property
    def fingerprint(self) -> str:
        import hashlib

        blob = json.dumps([self.sha256, sorted(self.inputs.items())]).encode()
        return hashlib.sha256(blob).hexdigest()


@dataclass(frozen=True)
class RunKey:
    """One batch of episodes: the unit that is stored, skipped and resumed."""

    partner_id: str
    category: str
    layout: str
    seat: int
    seed: int
    episodes: int


@dataclass(frozen=True)
class RunResult:
    """The per-episode results of one run.

    Attributes:
        returns: (episodes,) float64 sparse team return.
        shaped: (episodes,) float64 shaped return of the submission's seat.
        partner_shaped: (episodes,) float64 shaped return of the partner's seat.
        started: ISO 8601 UTC start time.
        wall_s: seconds the run took.
        submission_s: seconds spent inside the submission's calls.
    """

    returns: np.ndarray
    shaped: np.ndarray
    partner_shaped: np.ndarray
    started: str
    wall_s: float
    submission_s: float


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class Store:
    """An open results file; creates or migrates it on open. Use as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
            self.db.execute("PRAGMA journal_mode = WAL")
        except sqlite3.DatabaseError as err:
            raise StoreError(
                f"results file {self.path} is not an SQLite database ({err}); pass another --db"
            ) from None
        self.db.execute("PRAGMA synchronous = FULL")
        self.db.execute("PRAGMA foreign_keys = ON")
        migrate(self.db, self.path)

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def submission_id(self, record: SubmissionRecord) -> int:
        """The id of the row for `record`, created if new."""
        key = (record.name, record.fingerprint, record.ahtbench_version, record.partner_set_version)
        with self.db:
            self.db.execute("BEGIN IMMEDIATE")
            row = self.db.execute(
                "SELECT id FROM submissions WHERE name = ? AND fingerprint = ? "
                "AND ahtbench_version = ? AND partner_set_version = ?",
                key,
            ).fetchone()
            if row:
                return row[0]
            cur = self.db.execute(
                "INSERT INTO submissions (name, kind, path, sha256, fingerprint, inputs, "
                "is_reference, ahtbench_version, partner_set_version, created) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    record.name,
                    record.kind,
                    record.path,
                    record.sha256,
                    record.fingerprint,
                    json.dumps(record.inputs, sort_keys=True),
                    int(record.is_reference),
                    record.ahtbench_version,
                    record.partner_set_version,
                    now(),
                ),
            )
            return cur.lastrowid

    def finished(self, submission_id: int) -> set[RunKey]:
        """The runs of a submission that are done (a rerun skips them)."""
        rows = self.db.execute(
            "SELECT partner_id, category, layout, seat, seed, episodes FROM runs "
            "WHERE submission_id = ? AND status = 'done'",
            (submission_id,),
        )
        return {RunKey(*row) for row in rows}

    def record_runs(self, submission_id: int, runs: list[tuple[RunKey, RunResult]]) -> None:
        """Store finished runs and their episodes in one transaction (replacing failed tries)."""
        for key, result in runs:
            for name in ("returns", "shaped", "partner_shaped"):
                if np.shape(getattr(result, name)) != (key.episodes,):
                    raise ValueError(f"{name} must have shape ({key.episodes},)")
        with self.db:
            self.db.execute("BEGIN IMMEDIATE")
            for key, result in runs:
                self._insert_run(submission_id, key, result)

    def record_run(self, submission_id: int, key: RunKey, result: RunResult) -> None:
        """Store one finished run and its episodes in one transaction."""
        self.record_runs(submission_id, [(key, result)])

    def _insert_run(self, submission_id: int, key: RunKey, result: RunResult) -> None:
        n = key.episodes
        returns = np.asarray(result.returns, np.float64)
        soups = np.rint(returns / DELIVERY_REWARD).astype(np.int64)
        self._delete_failed(submission_id, key)
        cur = self.db.execute(
            "INSERT INTO runs (submission_id, partner_id, category, layout, seat, seed, "
            "episodes, status, started, finished, wall_s, submission_s) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, 'done', ?, ?, ?, ?)",
            (
                submission_id,
                key.partner_id,
                key.category,
                key.layout,
                key.seat,
                key.seed,
                n,
                result.started,
                now(),
                float(result.wall_s),
                float(result.submission_s),
            ),
        )
        run_id = cur.lastrowid
        self.db.executemany(
            "INSERT INTO episodes (run_id, episode, return, soups, shaped, partner_shaped) "
            "VALUES (?, ?, ?, ?, ?, ?)",
            zip(
                [run_id] * n,
                range(n),
                map(float, returns),
                map(int, soups),
                map(float, result.shaped),
                map(float, result.partner_shaped),
                strict=True,
            ),
        )

    def record_failure(
        self, submission_id: int, key: RunKey, error: str, started: str, wall_s: float
    ) -> None:
        """Note that a run failed (a rerun tries it again); never touches finished runs."""
        with self.db:
            self.db.execute("BEGIN IMMEDIATE")
            self._delete_failed(submission_id, key)
            self.db.execute(
                "INSERT OR IGNORE INTO runs (submission_id, partner_id, category, layout, seat, "
                "seed, episodes, status, error, started, finished, wall_s, submission_s) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, 'failed', ?, ?, ?, ?, 0)",
                (
                    submission_id,
                    key.partner_id,
                    key.category,
                    key.layout,
                    key.seat,
                    key.seed,
                    key.episodes,
                    error,
                    started,
                    now(),
                    float(wall_s),
                ),
            )

    def _delete_failed(self, submission_id: int, key: RunKey) -> None:
        self.db.execute(
            "DELETE FROM runs WHERE submission_id = ? AND partner_id = ? AND layout = ? "
            "AND seat = ? AND seed = ? AND episodes = ? AND status = 'failed'",
            (submission_id, key.partner_id, key.layout, key.seat, key.seed, key.episodes),
        )

    def submissions(self) -> pd.DataFrame:
        """One row per submission."""
        import pandas as pd

        return pd.read_sql_query("SELECT * FROM submissions ORDER BY id", self.db)

    def episodes(self, submission_ids: Iterable[int] | None = None) -> pd.DataFrame:
        """Tidy results: one row per episode of every finished run.

        Args:
            submission_ids: only these submissions (default all).

        Returns:
            DataFrame with columns submission_id, name, is_reference, partner_id, category,
            layout, seat, seed, episodes, episode, return, soups, shaped, partner_shaped; sorted
            by submission, partner, layout, seat, seed, episode.
        """
        import pandas as pd

        query = (
            "SELECT s.id AS submission_id, s.name, s.is_reference, r.partner_id, r.category, "
            "r.layout, r.seat, r.seed, r.episodes, e.episode, e.return, e.soups, e.shaped, "
            "e.partner_shaped FROM episodes e JOIN runs r ON e.run_id = r.id "
            "JOIN submissions s ON r.submission_id = s.id WHERE r.status = 'done'"
        )
        params: list = []
        if submission_ids is not None:
            ids = list(submission_ids)
            query += f" AND s.id IN ({','.join('?' * len(ids))})"
            params += ids
        query += " ORDER BY s.id, r.partner_id, r.layout, r.seat, r.seed, r.episodes, e.episode"
        return pd.read_sql_query(query, self.db, params=params)

    def runs(self, submission_id: int | None = None) -> pd.DataFrame:
        """One row per run (finished or failed)."""
        import pandas as pd

        query = "SELECT * FROM runs"
        params: tuple = ()
        if submission_id is not None:
            query += " WHERE submission_id = ?"
            params = (submission_id,)
        return pd.read_sql_query(query + " ORDER BY id", self.db, params=params)

    def integrity(self) -> str:
        """SQLite's integrity_check: "ok" for a healthy file."""
        return self.db.execute("PRAGMA integrity_check").fetchone()[0]


def migrate(db: sqlite3.Connection, path: Path | str = "the results file") -> int:
    """Bring a database to `SCHEMA_VERSION`; returns the version it had.

    Raises:
        StoreError: the file was written by a newer ahtbench.
    """
    version = db.execute("PRAGMA user_version").fetchone()[0]
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"results file {path} has schema version {version}, newer than this "
            f"ahtbench's {SCHEMA_VERSION}; upgrade ahtbench or pass another --db"
        )
    for target in range(version + 1, SCHEMA_VERSION + 1):
        # executescript commits first, so the migration is one explicit transaction of its own.
        try:
            db.executescript(
                f"BEGIN IMMEDIATE; {MIGRATIONS[target]}; PRAGMA user_version = {target}; COMMIT;"
            )
        except sqlite3.Error:
            if db.in_transaction:
                db.rollback()
            raise
    return version
