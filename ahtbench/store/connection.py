"""Opening a results file, waiting out other writers, and turning SQLite errors into one line.

Every failure to read or write a results file becomes a `StoreError` that names the file and
says what to do; the file itself is never replaced or rewritten to recover.
"""

from __future__ import annotations

import os
import random
import sqlite3
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

from ahtbench.store.schema import StoreError

T = TypeVar("T")

TIMEOUT_ENV = "AHTBENCH_DB_TIMEOUT"
DEFAULT_TIMEOUT_S = 60.0
_BUSY_CODES = (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED)
_DAMAGED_CODES = (sqlite3.SQLITE_CORRUPT, sqlite3.SQLITE_NOTADB)


def busy_timeout_s() -> float:
    """How long a store waits for another process's lock: $AHTBENCH_DB_TIMEOUT or 60 s."""
    value = os.environ.get(TIMEOUT_ENV, "")
    try:
        return max(0.0, float(value)) if value else DEFAULT_TIMEOUT_S
    except ValueError:
        raise StoreError(f"{TIMEOUT_ENV}={value!r} is not a number of seconds") from None


def _code(err: BaseException) -> int | None:
    code = getattr(err, "sqlite_errorcode", None)
    return None if code is None else code & 0xFF  # the primary code of an extended one


def is_busy(err: BaseException) -> bool:
    if _code(err) in _BUSY_CODES:
        return True
    return isinstance(err, sqlite3.OperationalError) and "locked" in str(err)


def _sqlite_error(err: BaseException) -> BaseException | None:
    """The sqlite3 error behind `err` (pandas wraps them in its own DatabaseError)."""
    while err is not None and not isinstance(err, sqlite3.Error):
        if type(err).__name__ != "DatabaseError":
            return None
        err = err.__cause__ or err.__context__
    return err


def store_error(err: BaseException, path: Path, holders: str = "") -> StoreError | None:
    """One line for a failure of SQLite on `path`, or None if `err` is not one.

    Args:
        holders: what is known of other processes using the file, for busy errors.
    """
    cause = _sqlite_error(err)
    if cause is None:
        return None
    text = str(cause)
    if is_busy(cause):
        who = f" ({holders})" if holders else ""
        return StoreError(
            f"results file {path} stayed locked by another process for over "
            f"{busy_timeout_s():g} s{who}; wait for it to finish and rerun (raise "
            f"{TIMEOUT_ENV} to wait longer), or pass another --db"
        )
    if _code(cause) in _DAMAGED_CODES or "not a database" in text or "malformed" in text:
        return StoreError(
            f"results file {path} is damaged or not an ahtbench results file ({text}); it was "
            f"left as it is: restore it from a copy (ahtbench store backup makes one), see "
            f"`ahtbench store check --db {path}`, or pass another --db"
        )
    if "readonly" in text or "read-only" in text:
        return StoreError(
            f"results file {path} cannot be written ({text}); make it and its directory "
            "writable, or pass another --db"
        )
    if "unable to open" in text or "disk I/O" in text:
        return StoreError(
            f"results file {path} cannot be opened or its directory is gone ({text}); check "
            "that the directory exists and is writable, or pass another --db"
        )
    if "full" in text:
        return StoreError(f"results file {path}: the disk is full ({text}); free space, rerun")
    return StoreError(f"results file {path} cannot be used ({text}); pass another --db")


def lock_holders(path: Path) -> list[str]:
    """'pid N (command line)' of the other processes holding SQLite's write lock on `path`
    (Linux, from /proc/locks; [] where that cannot be read). In WAL mode the writer locks a byte
    of the -shm file; in rollback-journal mode it locks bytes of the file itself."""
    inodes = set()
    for candidate in (path, Path(f"{path}-shm")):
        try:
            st = os.stat(candidate)
        except OSError:
            continue
        inodes.add(f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}")
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return []
    pids = []
    for line in lines:
        fields = line.split()
        if "->" in fields:  # a lock request waiting for another one, not a held lock
            continue
        if len(fields) >= 6 and fields[3] == "WRITE" and fields[5] in inodes:
            pid = int(fields[4])
            if pid != os.getpid() and pid not in pids:
                pids.append(pid)
    return [f"pid {pid} ({_command(pid)})" for pid in pids]


def _command(pid: int) -> str:
    try:
        words = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "gone"
    text = " ".join(" ".join(w.decode(errors="replace").split()) for w in words if w)
    return text if len(text) <= 80 else text[:77] + "..."


def retry_busy(action: Callable[[], T], deadline: float) -> T:
    """Run `action`, retrying with jittered exponential backoff while SQLite says busy.

    SQLite's own busy handler already waits for most locks; this covers the cases where it
    returns SQLITE_BUSY at once (a lock upgrade that would deadlock, WAL recovery, changing
    the journal mode). Past `deadline` (time.monotonic()) the busy error is raised.
    """
    pause = 0.005
    while True:
        try:
            return action()
        except sqlite3.Error as err:
            if not is_busy(err) or time.monotonic() >= deadline:
                raise
        time.sleep(min(pause * (1 + random.random()), max(0.0, deadline - time.monotonic())))
        pause = min(pause * 2, 0.5)


def connect(path: Path) -> sqlite3.Connection:
    """An autocommit connection (transactions are explicit) whose busy handler waits the bound."""
    db = sqlite3.connect(path, timeout=busy_timeout_s(), isolation_level=None)
    db.execute("PRAGMA foreign_keys = ON")
    return db


def create_new(path: Path, initialize: Callable[[sqlite3.Connection], None]) -> None:
    """Create the results file at `path` complete or not at all.

    The schema is written to a private file beside it, which is then hard-linked into place.
    So a results file never exists half made, and an empty file at the path always means damage,
    never a store being created (`open_store` refuses it). If another process links its file
    first, that one is used.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise StoreError(
            f"cannot create the directory of results file {path} ({err.strerror}); "
            "pass another --db"
        ) from None
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{random.getrandbits(32):08x}.new")
    try:
        db = sqlite3.connect(tmp, isolation_level=None)
        try:
            db.execute("PRAGMA journal_mode = WAL")  # recorded in the header: the file stays WAL
            initialize(db)
        finally:
            db.close()  # checkpoints, so the new file holds everything and no -wal is left
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass  # another process created it first
        except OSError:  # no hard links on this filesystem: create it in place, same schema
            if not path.exists():
                os.replace(tmp, path)
    except sqlite3.Error as err:
        raise store_error(err, path) from None
    except OSError as err:
        raise StoreError(
            f"cannot create results file {path} ({err.strerror}); pass another --db"
        ) from None
    finally:
        for suffix in ("", "-wal", "-shm", "-journal"):
            Path(f"{tmp}{suffix}").unlink(missing_ok=True)


def check_openable(path: Path) -> None:
    """Refuse what can only be damage or a mistake, before SQLite touches the file."""
    if path.is_dir():
        raise StoreError(f"results file {path} is a directory; pass a file to --db")
    if path.stat().st_size == 0:
        raise StoreError(
            f"results file {path} is empty (0 bytes): it was truncated or is not a results "
            "file, and was left as it is; restore it from a copy, delete it to start a new "
            "one, or pass another --db"
        )


@contextmanager
def translated(path: Path, holders: Callable[[], str] = lambda: "") -> Iterator[None]:
    """Turn any SQLite error inside the block into a one-line StoreError about `path`."""
    try:
        yield
    except StoreError:
        raise
    except Exception as err:
        error = store_error(err, path, holders() if is_busy(_sqlite_error(err) or err) else "")
        if error is None:
            raise
        raise error from None
