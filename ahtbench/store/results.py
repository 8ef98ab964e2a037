"""`Store`: an open results file, with every read and write the evaluator and leaderboard use."""

from __future__ import annotations

import functools
import json
import os
import sqlite3
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ahtbench.overcooked.engine import DELIVERY_REWARD
from ahtbench.store import claims
from ahtbench.store.claims import Claimant, PairClaim
from ahtbench.store.connection import (
    busy_timeout_s,
    check_openable,
    connect,
    create_new,
    is_busy,
    lock_holders,
    retry_busy,
    store_error,
    translated,
)
from ahtbench.store.records import (
    EPISODE_COLUMNS,
    RunKey,
    RunResult,
    SubmissionRecord,
    now,
    pack_episodes,
    unpack_episodes,
)
from ahtbench.store.schema import (
    SCHEMA_VERSION,
    StoreError,
    check_version,
    migrate,
    schema_version,
)

if TYPE_CHECKING:
    import pandas as pd


SQLITE_HEADER = b"SQLite format 3\x00"


_FD_CACHE: dict[tuple[int, int], int] = {}


def _header(identity: tuple[int, int]) -> bytes | None:
    """The first bytes of the open database file, read through a descriptor SQLite holds
    (Linux; None elsewhere). Opening the file anew is not an option: closing that descriptor
    would drop every POSIX lock this process holds on it, SQLite's included."""

    def read(fd: int) -> bytes | None:
        try:
            st = os.fstat(fd)
            if (st.st_dev, st.st_ino) == identity:
                return os.pread(fd, len(SQLITE_HEADER), 0)
        except OSError:
            pass
        return None

    fd = _FD_CACHE.get(identity)
    if fd is not None and (header := read(fd)) is not None:
        return header
    try:
        fds = [int(name) for name in os.listdir("/proc/self/fd")]
    except OSError:
        return None
    for fd in fds:
        if (header := read(fd)) is not None:
            _FD_CACHE[identity] = fd
            return header
    return None


def _soups(returns: np.ndarray) -> np.ndarray:
    """Soups delivered, from the sparse team return (each soup is worth DELIVERY_REWARD)."""
    return np.rint(returns / DELIVERY_REWARD).astype(np.int64)


def _guarded(method):
    """Report SQLite failures inside `method` as one-line StoreErrors naming the file."""

    @functools.wraps(method)
    def wrapper(self: Store, *args, **kwargs):
        with translated(self.path, self.holders):
            return method(self, *args, **kwargs)

    return wrapper


class Store:
    """An open results file; creates or migrates it on open. Use as a context manager.

    Any number of processes may open one file at once: writes are short ``BEGIN IMMEDIATE``
    transactions that wait for each other (up to $AHTBENCH_DB_TIMEOUT, default 60 s), and
    readers see a consistent snapshot (`snapshot`) without blocking writers (WAL). Every failure
    of SQLite inside the ``with`` block, including queries on `db` made by other modules,
    surfaces as one `StoreError` naming the file.

    Args:
        path: the results file; created (with its directory) if it does not exist.
        readonly: open an existing file for reading only: never created, never migrated from
            a version that readers understand, and written to by nothing.
    """

    def __init__(self, path: str | Path, readonly: bool = False) -> None:
        self.path = Path(path)
        self.readonly = readonly
        self.me = Claimant.current()
        self.db: sqlite3.Connection | None = None
        self.file_version = 0  # the schema version of the file itself, once open
        with translated(self.path, self.holders):
            if not self.path.exists():
                if readonly:
                    raise StoreError(f"results file {self.path} does not exist; pass another --db")
                create_new(self.path, lambda db: migrate(db, self.path))
            check_openable(self.path)
            self.db = connect(self.path)
            try:
                self._identity = self._file_identity()
                self._open()
            except BaseException:
                self.db.close()
                raise

    def _open(self) -> None:
        deadline = time.monotonic() + busy_timeout_s()
        if self.readonly:
            version = self.file_version = schema_version(self.db)
            check_version(version, self.path)
            if version < SCHEMA_VERSION:
                self.db = retry_busy(self._migrated_copy, deadline)
            self.db.execute("PRAGMA query_only = ON")
            return
        retry_busy(lambda: self.db.execute("PRAGMA journal_mode = WAL").fetchone(), deadline)
        self.db.execute("PRAGMA synchronous = FULL")
        # A damaged file is reported before anything is written to it (about 15 ms per MB).
        problem = retry_busy(lambda: self.db.execute("PRAGMA quick_check(1)").fetchone(), deadline)
        if problem[0] != "ok":
            raise StoreError(
                f"results file {self.path} is damaged ({problem[0]}); it was left as it is: "
                f"restore it from a copy, see `ahtbench store check --db {self.path}`, or pass "
                "another --db"
            )
        retry_busy(lambda: migrate(self.db, self.path), deadline)
        self.file_version = SCHEMA_VERSION

    def _migrated_copy(self) -> sqlite3.Connection:
        """An older file read through a migrated copy in memory: the reader sees the current
        tables, and the file stays byte for byte as it is (it may be another ahtbench's)."""
        copy = sqlite3.connect(":memory:", isolation_level=None)
        try:
            self.db.backup(copy)
            migrate(copy, self.path)
        except BaseException:
            copy.close()
            raise
        self.db.close()
        return copy

    def close(self) -> None:
        if self.db is not None:
            if not self.readonly and self._holds_claims():
                self._release_claims()
            self.db.close()
            self.db = None

    def _holds_claims(self) -> bool:
        try:
            return claims.holds_any(self.db, self.me)
        except sqlite3.Error:
            return False

    def __enter__(self) -> Store:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        error = None
        if exc is not None and not isinstance(exc, StoreError):
            error = store_error(exc, self.path, self.holders() if is_busy(exc) else "")
        self.close()
        if error is not None:
            raise error from None

    # -- transactions --------------------------------------------------------------------------

    def _file_identity(self) -> tuple[int, int]:
        st = os.stat(self.path)
        return st.st_dev, st.st_ino

    def _check_same_file(self) -> None:
        """Refuse to write into a file that was deleted or replaced since it was opened (SQLite
        would go on writing to the unlinked file, and the runs would be lost unseen)."""
        # stat only: opening and closing the file here would drop SQLite's POSIX locks on it.
        try:
            same = self._file_identity() == self._identity
        except FileNotFoundError:
            same = False
        if not same:
            raise StoreError(
                f"results file {self.path} was deleted or replaced (or its directory removed) "
                "while ahtbench was using it; nothing more was written; rerun to store the "
                "missing runs in the file now at that path, or pass another --db"
            )
        if _header(self._identity) not in (None, SQLITE_HEADER):
            raise StoreError(
                f"results file {self.path} was overwritten while ahtbench was using it (it is "
                "no longer an SQLite database); nothing more was written; restore it from a "
                "copy (ahtbench store backup makes one), then rerun"
            )

    @contextmanager
    def write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: takes the write lock first (``BEGIN IMMEDIATE``), waiting for
        other writers with a bounded backoff, and commits everything or nothing."""
        if self.readonly:
            raise StoreError(f"results file {self.path} was opened read-only")
        deadline = time.monotonic() + busy_timeout_s()
        retry_busy(lambda: self.db.execute("BEGIN IMMEDIATE"), deadline)
        try:
            self._check_same_file()
            yield self.db
            retry_busy(lambda: self.db.execute("COMMIT"), deadline)
        except BaseException:
            if self.db.in_transaction:
                self.db.execute("ROLLBACK")
            raise

    @contextmanager
    def snapshot(self) -> Iterator[Store]:
        """Reads inside the block all see the file as it was at their first read (WAL readers
        block no writer, and no writer changes what they see)."""
        with translated(self.path, self.holders):
            self.db.execute("BEGIN DEFERRED")
            try:
                yield self
            finally:
                if self.db.in_transaction:
                    self.db.execute("COMMIT")

    def holders(self) -> str:
        """What is known of other processes using this file: who holds its write lock, and
        what ahtbench processes with claims on it do ("" if nothing is known)."""
        parts = []
        if locks := lock_holders(self.path):
            parts.append("write lock held by " + ", ".join(locks))
        try:
            live = claims.live_claims(self.db, self.me) if self.db is not None else []
        except sqlite3.Error:
            live = []
        if live:
            parts.append("ahtbench processes on it: " + "; ".join(live))
        return "; ".join(parts)

    # -- submissions and runs ------------------------------------------------------------------

    @_guarded
    def submission_id(self, record: SubmissionRecord) -> int:
        """The id of the row for `record`, created if new."""
        key = (record.name, record.fingerprint, record.ahtbench_version, record.partner_set_version)
        query = (
            "SELECT id FROM submissions WHERE name = ? AND fingerprint = ? "
            "AND ahtbench_version = ? AND partner_set_version = ?"
        )
        row = self.db.execute(query, key).fetchone()
        if row:  # the common case (a rerun, a reference) takes no write lock
            return row[0]
        with self.write() as db:
            row = db.execute(query, key).fetchone()
            if row:
                return row[0]
            cur = db.execute(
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

    @_guarded
    def finished_before(
        self, name: str, sha256: str, ahtbench_version: str, partner_set_version: str
    ) -> set[RunKey]:
        """The done runs of the newest submission of this name, agent file and versions: what
        a rerun of it will likely skip, known before the submission has loaded (its
        fingerprint also covers the files it opens while loading)."""
        row = self.db.execute(
            "SELECT max(id) FROM submissions WHERE name = ? AND sha256 = ? "
            "AND ahtbench_version = ? AND partner_set_version = ?",
            (name, sha256, ahtbench_version, partner_set_version),
        ).fetchone()
        return set() if row[0] is None else self.finished(row[0])

    @_guarded
    def finished(self, submission_id: int) -> set[RunKey]:
        """The runs of a submission that are done (a rerun skips them)."""
        rows = self.db.execute(
            "SELECT partner_id, category, layout, seat, seed, episodes FROM runs "
            "WHERE submission_id = ? AND status = 'done'",
            (submission_id,),
        )
        return {RunKey(*row) for row in rows}

    @_guarded
    def record_runs(self, submission_id: int, runs: list[tuple[RunKey, RunResult]]) -> int:
        """Store finished runs and their episodes in one transaction (replacing failed tries).

        A run already stored as done is kept and the new one skipped: runs are deterministic,
        so two processes evaluating the same submission store the same numbers, and the first
        one wins. Storing ends every claim on the runs' pairs and renews this process's other
        claims. Returns the number of runs written.
        """
        keys = [key for key, _ in runs]
        if len(set(keys)) != len(keys):
            raise ValueError("the same run key appears twice in one record_runs call")
        for key, result in runs:
            for name in ("returns", "shaped", "partner_shaped"):
                if np.shape(getattr(result, name)) != (key.episodes,):
                    raise ValueError(f"{name} must have shape ({key.episodes},)")
        with self.write() as db:
            done = self.finished(submission_id)
            written = 0
            for key, result in runs:
                if key not in done:
                    self._insert_run(submission_id, key, result)
                    written += 1
            pairs = {
                PairClaim(submission_id, k.partner_id, k.layout, k.seed, k.episodes) for k in keys
            }
            claims.finish(db, sorted(pairs, key=PairClaim.values))
            claims.renew(db, self.me)
        return written

    def record_run(self, submission_id: int, key: RunKey, result: RunResult) -> None:
        """Store one finished run and its episodes in one transaction."""
        self.record_runs(submission_id, [(key, result)])

    def _insert_run(self, submission_id: int, key: RunKey, result: RunResult) -> None:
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
                key.episodes,
                result.started,
                now(),
                float(result.wall_s),
                float(result.submission_s),
            ),
        )
        self.db.execute(
            "INSERT INTO run_episodes (run_id, data) VALUES (?, ?)",
            (cur.lastrowid, pack_episodes(result.returns, result.shaped, result.partner_shaped)),
        )

    @_guarded
    def record_failure(
        self, submission_id: int, key: RunKey, error: str, started: str, wall_s: float
    ) -> None:
        """Note that a run failed (a rerun tries it again); never touches finished runs."""
        with self.write() as db:
            self._delete_failed(submission_id, key)
            db.execute(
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

    # -- claims on shared work (see ahtbench/store/claims.py) ---------------------------------

    @_guarded
    def claim_pairs(
        self, keys: list[PairClaim], activity: str, lease_s: float = claims.LEASE_S
    ) -> list[str]:
        """Claim pairs to compute them, all in one transaction: per key claims.MINE, DONE
        (stored already) or TAKEN (another live process computes it).

        Args:
            activity: what this process will do with them, shown to processes that wait.
        """
        with self.write() as db:
            return [claims.claim(db, key, self.me, activity, lease_s) for key in keys]

    @_guarded
    def pair_states(self, keys: list[PairClaim]) -> list[str]:
        """Per key claims.DONE, MINE, TAKEN or FREE (unclaimed, or its claimant died), read
        from one snapshot without taking the write lock."""
        with self.snapshot():
            return [claims.state(self.db, key, self.me) for key in keys]

    def _release_claims(self) -> None:
        """Give up what this process claimed and did not store, so that others take it over
        at once rather than when they notice it has gone."""
        try:
            with self.write() as db:
                claims.release_all(db, self.me)
        except (sqlite3.Error, StoreError):
            pass  # a damaged or locked file: the claims then expire with this process

    # -- reading -------------------------------------------------------------------------------

    @_guarded
    def submissions(self) -> pd.DataFrame:
        """One row per submission."""
        import pandas as pd

        return pd.read_sql_query("SELECT * FROM submissions ORDER BY id", self.db)

    @_guarded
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
            "r.layout, r.seat, r.seed, r.episodes, e.data FROM run_episodes e "
            "JOIN runs r ON e.run_id = r.id JOIN submissions s ON r.submission_id = s.id "
            "WHERE r.status = 'done'"
        )
        params: list = []
        if submission_ids is not None:
            ids = list(submission_ids)
            query += f" AND s.id IN ({','.join('?' * len(ids))})"
            params += ids
        query += " ORDER BY s.id, r.partner_id, r.layout, r.seat, r.seed, r.episodes"
        runs = pd.read_sql_query(query, self.db, params=params)
        values = [unpack_episodes(data) for data in runs.pop("data")]
        counts = [v.shape[1] for v in values]
        df = runs.loc[runs.index.repeat(counts)].reset_index(drop=True)
        df["episode"] = np.concatenate([np.arange(n) for n in counts] or [[]]).astype(np.int64)
        columns = np.concatenate(values, axis=1) if values else np.empty((3, 0))
        for name, column in zip(EPISODE_COLUMNS, columns, strict=True):
            df[name] = column
        df.insert(df.columns.get_loc("shaped"), "soups", _soups(df["return"].to_numpy()))
        return df

    @_guarded
    def runs(self, submission_id: int | None = None) -> pd.DataFrame:
        """One row per run (finished or failed)."""
        import pandas as pd

        query = "SELECT * FROM runs"
        params: tuple = ()
        if submission_id is not None:
            query += " WHERE submission_id = ?"
            params = (submission_id,)
        return pd.read_sql_query(query + " ORDER BY id", self.db, params=params)

    @_guarded
    def integrity(self) -> str:
        """SQLite's integrity_check: "ok" for a healthy file, else its problems, one a line."""
        rows = self.db.execute("PRAGMA integrity_check").fetchall()
        return "\n".join(row[0] for row in rows)
