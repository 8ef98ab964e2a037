"""Claims on shared work in a results file, so that concurrent evaluations compute it once.

The reference entries' pairs are shared by every submission evaluated into a file. The first
process to need a missing pair claims it (a row in ``claims``, written under the write lock) and
computes it; the others see the claim, wait, and use the stored runs. A claim is live while its
claimant's lease lasts (renewed each time the claimant stores runs) and, on the same host, while
the claimant's process exists: a killed process's claim is free at once, on another host after
the lease. Storing a pair's runs ends every claim on it.
"""

from __future__ import annotations

import os
import socket
import sqlite3
import time
from dataclasses import dataclass
from functools import cache
from pathlib import Path

LEASE_S = 600.0

DONE, MINE, TAKEN, FREE = "done", "mine", "taken", "free"


@dataclass(frozen=True)
class PairClaim:
    """The key of a claim: one pair (both seats) of one submission."""

    submission_id: int
    partner_id: str
    layout: str
    seed: int
    episodes: int

    def values(self) -> tuple:
        return (self.submission_id, self.partner_id, self.layout, self.seed, self.episodes)


_WHERE = "submission_id = ? AND partner_id = ? AND layout = ? AND seed = ? AND episodes = ?"


@dataclass(frozen=True)
class Claimant:
    """A process as a claim names it: host (with PID namespace), pid and the pid's start time."""

    host: str
    pid: int
    started: str

    @classmethod
    def current(cls) -> Claimant:
        return cls(_host(), os.getpid(), _process_started(os.getpid()))

    def is_running(self) -> bool:
        """Whether this process still runs (only meaningful on `host`)."""
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            pass  # exists, owned by another user
        return not self.started or _process_started(self.pid) == self.started


@cache
def _host() -> str:
    # Processes in different PID namespaces (containers) may share a host name but not pids.
    try:
        namespace = os.readlink("/proc/self/ns/pid")
    except OSError:
        namespace = ""
    return f"{socket.gethostname()}/{namespace}"


def _process_started(pid: int) -> str:
    """The start time of `pid` in clock ticks since boot (Linux), or "" where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    return stat.rpartition(")")[2].split()[19]  # field 22: starttime


def _is_live(row: tuple, me: Claimant, at: float) -> bool:
    host, pid, started, _activity, expires = row
    if expires < at:
        return False
    if host != me.host:
        return True  # cannot look at another host's processes: the lease decides
    return Claimant(host, pid, started).is_running()


def pair_done(db: sqlite3.Connection, key: PairClaim) -> bool:
    """Whether both seats of the pair are stored as done."""
    n = db.execute(
        f"SELECT COUNT(*) FROM runs WHERE {_WHERE} AND status = 'done'", key.values()
    ).fetchone()[0]
    return n >= 2


def _claim_row(db: sqlite3.Connection, key: PairClaim):
    return db.execute(
        f"SELECT host, pid, pid_started, activity, expires FROM claims WHERE {_WHERE}",
        key.values(),
    ).fetchone()


def state(db: sqlite3.Connection, key: PairClaim, me: Claimant) -> str:
    """DONE, MINE, TAKEN (a live claim of another process) or FREE; reads only."""
    if pair_done(db, key):
        return DONE
    row = _claim_row(db, key)
    if row is None or not _is_live(row, me, time.time()):
        return FREE
    return MINE if (row[0], row[1]) == (me.host, me.pid) else TAKEN


def claim(
    db: sqlite3.Connection, key: PairClaim, me: Claimant, activity: str, lease_s: float = LEASE_S
) -> str:
    """Claim the pair unless it is done or another live process holds it (call under the write
    lock); returns DONE, MINE or TAKEN."""
    current = state(db, key, me)
    if current in (DONE, TAKEN):
        return current
    db.execute(
        "INSERT OR REPLACE INTO claims (submission_id, partner_id, layout, seed, episodes, host, "
        "pid, pid_started, activity, claimed, expires) "
        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, datetime('now'), ?)",
        (*key.values(), me.host, me.pid, me.started, activity, time.time() + lease_s),
    )
    return MINE


def holds_any(db: sqlite3.Connection, me: Claimant) -> bool:
    row = db.execute("SELECT 1 FROM claims WHERE host = ? AND pid = ? LIMIT 1", (me.host, me.pid))
    return row.fetchone() is not None


def release_all(db: sqlite3.Connection, me: Claimant) -> None:
    """Drop my claims (work given up: the next process that needs it computes it)."""
    db.execute("DELETE FROM claims WHERE host = ? AND pid = ?", (me.host, me.pid))


def finish(db: sqlite3.Connection, keys: list[PairClaim]) -> None:
    """End every claim on pairs that are now stored."""
    db.executemany(f"DELETE FROM claims WHERE {_WHERE}", [k.values() for k in keys])


def renew(db: sqlite3.Connection, me: Claimant, lease_s: float = LEASE_S) -> None:
    db.execute(
        "UPDATE claims SET expires = ? WHERE host = ? AND pid = ?",
        (time.time() + lease_s, me.host, me.pid),
    )


def claimed_submissions(db: sqlite3.Connection, me: Claimant) -> set[int]:
    """Ids of the submissions on which some process (me included) holds a live claim."""
    rows = db.execute(
        "SELECT submission_id, host, pid, pid_started, activity, expires FROM claims"
    ).fetchall()
    at = time.time()
    return {row[0] for row in rows if _is_live(row[1:], me, at)}


def live_claims(db: sqlite3.Connection, me: Claimant) -> list[str]:
    """'pid N (activity)' for every live claim of another process."""
    rows = db.execute(
        "SELECT host, pid, pid_started, activity, expires FROM claims ORDER BY pid"
    ).fetchall()
    at = time.time()
    return [
        f"pid {row[1]} {row[3]}"
        for row in rows
        if _is_live(row, me, at) and (row[0], row[1]) != (me.host, me.pid)
    ]
