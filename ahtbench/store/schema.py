"""The results file's schema: its versions, and the migrations that bring older files up to date.

The version is SQLite's ``PRAGMA user_version``. `migrate` reads it and applies every missing
migration inside one ``BEGIN IMMEDIATE`` transaction, so that processes opening a new or old file
at the same time never apply a migration twice: the first one upgrades it, the others find it
current.
"""

from __future__ import annotations

import itertools
import sqlite3
from collections.abc import Callable
from pathlib import Path

from ahtbench.errors import UserError
from ahtbench.store.records import pack_episodes

SCHEMA_VERSION = 4


def _pack_episodes_per_run(db: sqlite3.Connection) -> None:
    """Version 4: a run's episodes are one row of `run_episodes` (`pack_episodes`), not a row
    each: the bundled file's 379k episodes took 7.3 MB as rows."""
    db.execute(
        "CREATE TABLE run_episodes ("
        " run_id INTEGER PRIMARY KEY REFERENCES runs(id) ON DELETE CASCADE,"
        " data BLOB NOT NULL)"  # records.pack_episodes: return, shaped, partner_shaped
    )
    rows = db.execute(
        "SELECT run_id, return, shaped, partner_shaped FROM episodes ORDER BY run_id, episode"
    )
    packed = []
    for run_id, episodes in itertools.groupby(rows, key=lambda row: row[0]):
        _, returns, shaped, partner_shaped = zip(*episodes, strict=True)
        packed.append((run_id, pack_episodes(returns, shaped, partner_shaped)))
    db.executemany("INSERT INTO run_episodes (run_id, data) VALUES (?, ?)", packed)
    db.execute("DROP TABLE episodes")


# MIGRATIONS[v] turns a version v - 1 file into version v (0 = empty file): SQL statements, or
# a function for what SQL alone cannot do.
Migration = str | Callable[[sqlite3.Connection], None]
MIGRATIONS: dict[int, Migration] = {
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
    # Claims on shared work (the reference entries' pairs): one process computes a missing pair
    # while the others wait for it (see ahtbench/store/claims.py).
    3: """
    CREATE TABLE claims (
        submission_id INTEGER NOT NULL REFERENCES submissions(id),
        partner_id TEXT NOT NULL,
        layout TEXT NOT NULL,
        seed INTEGER NOT NULL,
        episodes INTEGER NOT NULL,
        host TEXT NOT NULL,                -- host name and PID namespace of the claimant
        pid INTEGER NOT NULL,
        pid_started TEXT NOT NULL,         -- its start time: a reused pid is not the claimant
        activity TEXT NOT NULL,            -- what it does, for messages to those who wait
        claimed TEXT NOT NULL,
        expires REAL NOT NULL,             -- unix time; renewed whenever the claimant stores
        PRIMARY KEY (submission_id, partner_id, layout, seed, episodes)
    ) WITHOUT ROWID;
    """,
    4: _pack_episodes_per_run,
}


class StoreError(UserError):
    """A results file that cannot be used as it is; the message names it and says what to do."""


def schema_version(db: sqlite3.Connection) -> int:
    return db.execute("PRAGMA user_version").fetchone()[0]


def check_version(version: int, path: Path | str) -> None:
    """Refuse a file written by a newer ahtbench (its tables may mean something else)."""
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"results file {path} has schema version {version}, newer than this "
            f"ahtbench's {SCHEMA_VERSION}; upgrade ahtbench or pass another --db"
        )


def _statements(script: str) -> list[str]:
    """Split a migration into statements (executescript would commit the open transaction)."""
    statements, buffer = [], ""
    for line in script.splitlines(keepends=True):
        buffer += line
        if sqlite3.complete_statement(buffer):
            statements.append(buffer.strip())
            buffer = ""
    if buffer.strip():
        statements.append(buffer.strip())
    return [s for s in statements if s.strip(" ;\n")]


def migrate(db: sqlite3.Connection, path: Path | str = "the results file") -> int:
    """Bring a database to `SCHEMA_VERSION` in one transaction; returns the version it had.

    The version is read after ``BEGIN IMMEDIATE`` has taken the write lock, so a concurrent
    process's migration is seen and never repeated. A failing migration rolls everything back.
    `db` must be in autocommit mode (``isolation_level=None``).

    Raises:
        StoreError: the file was written by a newer ahtbench.
    """
    version = schema_version(db)
    check_version(version, path)
    if version == SCHEMA_VERSION:  # the common case takes no write lock
        return version
    db.execute("BEGIN IMMEDIATE")
    try:
        version = schema_version(db)
        check_version(version, path)
        for target in range(version + 1, SCHEMA_VERSION + 1):
            migration = MIGRATIONS[target]
            if callable(migration):
                migration(db)
                continue
            for statement in _statements(migration):
                db.execute(statement)
        if version < SCHEMA_VERSION:
            db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        db.execute("COMMIT")
    except BaseException:
        if db.in_transaction:
            db.execute("ROLLBACK")
        raise
    return version
