"""A results file under concurrency and damage: migrations applied once, busy writers waited for
with a bound, and a corrupt, locked, vanished or unwritable file reported in one line and left as
it was; `ahtbench store check` and `ahtbench store backup`."""

import contextlib
import hashlib
import io
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ahtbench import cli
from ahtbench.store import RunKey, RunResult, Store, StoreError, SubmissionRecord
from ahtbench.store import schema as store_schema
from ahtbench.store.connection import TIMEOUT_ENV, retry_busy

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "agents" / "examples"


def _record(name="agent"):
    return SubmissionRecord(name, "python", f"/x/{name}.py", "a" * 64, {}, "0.1.0", "fake-1")


def _key(seat=0):
    return RunKey("idle/cramped_room-v1", "floor", "cramped_room", seat, 1234, 3)


def _result():
    return RunResult(np.full(3, 20.0), np.zeros(3), np.ones(3), "2025-01-01T00:00:00", 1.0, 0.5)


def _filled(path: Path, submissions: int = 1) -> Path:
    with Store(path) as s:
        for i in range(submissions):
            sid = s.submission_id(_record(f"agent{i}"))
            s.record_runs(sid, [(_key(0), _result()), (_key(1), _result())])
    return path


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _ahtbench(*args) -> subprocess.CompletedProcess:
    """Run the `ahtbench` command in this process (as a user would, minus the start-up)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(args))
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def _one_line_error(proc: subprocess.CompletedProcess) -> str:
    """The error line of a command that failed as a user error should (exit 2, one line)."""
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


# -- schema creation and migration under concurrency ----------------------------------------

OPEN_SCRIPT = "import sys; from ahtbench.store import Store; Store(sys.argv[1]).close()"


def test_processes_creating_one_new_file_at_once_all_succeed(tmp_path):
    path = tmp_path / "new.sqlite"
    procs = [
        subprocess.Popen([sys.executable, "-c", OPEN_SCRIPT, str(path)], stderr=subprocess.PIPE)
        for _ in range(4)
    ]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, errors
    with Store(path) as s:
        assert s.integrity() == "ok"
        assert s.db.execute("PRAGMA user_version").fetchone()[0] == store_schema.SCHEMA_VERSION


def _version_2_file(path: Path) -> Path:
    con = sqlite3.connect(path, isolation_level=None)
    con.execute("PRAGMA journal_mode = WAL")
    for version in (1, 2):
        con.executescript(store_schema.MIGRATIONS[version])
    con.execute("PRAGMA user_version = 2")
    con.execute(
        "INSERT INTO submissions VALUES (1, 'old', 'python', '/x', 'a', 'f', '{}', 0, '0.1.0', "
        "'fake-1', '2025-01-01')"
    )
    con.close()
    return path


def test_processes_opening_an_old_file_at_once_migrate_it_once(tmp_path):
    path = _version_2_file(tmp_path / "old.sqlite")
    procs = [
        subprocess.Popen([sys.executable, "-c", OPEN_SCRIPT, str(path)], stderr=subprocess.PIPE)
        for _ in range(4)
    ]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, errors
    with Store(path) as s:
        assert s.db.execute("PRAGMA user_version").fetchone()[0] == store_schema.SCHEMA_VERSION
        assert s.submissions()["name"].tolist() == ["old"]


def test_migration_waiting_for_another_finds_the_file_current(tmp_path):
    path = _version_2_file(tmp_path / "old.sqlite")
    first = sqlite3.connect(path, isolation_level=None)
    first.execute("BEGIN IMMEDIATE")  # another process in the middle of migrating it
    for statement in store_schema._statements(store_schema.MIGRATIONS[3]):
        first.execute(statement)
    store_schema.MIGRATIONS[4](first)
    first.execute(f"PRAGMA user_version = {store_schema.SCHEMA_VERSION}")
    found = []
    second = sqlite3.connect(path, isolation_level=None, timeout=30, check_same_thread=False)
    waiter = threading.Thread(target=lambda: found.append(store_schema.migrate(second, path)))
    waiter.start()
    time.sleep(0.3)
    first.execute("COMMIT")
    waiter.join(timeout=30)
    assert found == [store_schema.SCHEMA_VERSION]  # read under the lock: nothing to apply


def test_newer_schema_is_refused_in_one_line(tmp_path):
    path = tmp_path / "new.sqlite"
    con = sqlite3.connect(path)
    con.execute(f"PRAGMA user_version = {store_schema.SCHEMA_VERSION + 1}")
    con.close()
    line = _one_line_error(_ahtbench("store", "check", "--db", str(path)))
    assert "newer" in line and str(path) in line


# -- busy writers ------------------------------------------------------------------------------


def test_write_waits_for_another_writer_to_finish(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    other = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    other.execute("BEGIN IMMEDIATE")
    threading.Timer(0.5, lambda: other.execute("COMMIT")).start()
    with Store(path) as s:
        assert s.submission_id(_record("new")) > 0


def test_write_locked_past_the_timeout_names_the_file(tmp_path, monkeypatch):
    monkeypatch.setenv(TIMEOUT_ENV, "0.3")
    path = _filled(tmp_path / "r.sqlite")
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    with Store(path) as s, pytest.raises(StoreError, match=f"{path} stayed locked .* over 0.3 s"):
        s.submission_id(_record("new"))
    other.execute("ROLLBACK")


def test_busy_errors_returned_at_once_are_retried():
    calls = []

    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise sqlite3.OperationalError("database is locked")
        return "done"

    assert retry_busy(flaky, time.monotonic() + 10) == "done" and len(calls) == 3


def test_busy_retries_stop_at_the_deadline():
    def always_busy():
        raise sqlite3.OperationalError("database is locked")

    with pytest.raises(sqlite3.OperationalError):
        retry_busy(always_busy, time.monotonic() + 0.1)


# -- readers -----------------------------------------------------------------------------------


def test_read_only_store_leaves_an_older_file_byte_for_byte(tmp_path):
    path = _version_2_file(tmp_path / "old.sqlite")
    before = _digest(path)
    with Store(path, readonly=True) as s:
        assert s.submissions()["name"].tolist() == ["old"]
    assert _digest(path) == before


def test_read_only_store_refuses_to_write(tmp_path):
    with Store(_filled(tmp_path / "r.sqlite"), readonly=True) as s, pytest.raises(StoreError):
        s.submission_id(_record("new"))


def test_read_only_store_of_a_missing_file_creates_nothing(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        Store(tmp_path / "none.sqlite", readonly=True)
    assert not (tmp_path / "none.sqlite").exists()


def test_snapshot_does_not_see_a_write_committed_after_its_first_read(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    with Store(path, readonly=True) as reader, reader.snapshot():
        before = len(reader.runs())
        with Store(path) as writer:  # commits while the snapshot is open
            writer.record_runs(writer.submission_id(_record("new")), [(_key(), _result())])
        assert len(reader.episodes()) == 3 * before
    with Store(path, readonly=True) as reader:
        assert len(reader.runs()) == before + 1


# -- damaged, vanished and unwritable files -------------------------------------------------


def test_zeroed_file_is_refused_and_left_as_it_is(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    path.write_bytes(bytes(path.stat().st_size))
    with pytest.raises(StoreError, match="not an ahtbench results file"):
        Store(path)
    assert path.read_bytes() == bytes(path.stat().st_size)


def test_empty_file_is_refused_not_made_a_fresh_store(tmp_path):
    path = tmp_path / "r.sqlite"
    path.write_bytes(b"")
    with pytest.raises(StoreError, match="empty"):
        Store(path)
    assert path.stat().st_size == 0


def _damage_pages(path: Path) -> None:
    data = bytearray(path.read_bytes())
    page = int.from_bytes(data[16:18], "big")
    for start in range(page, len(data), page):  # every page but the first (the header)
        data[start : start + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))


def test_file_with_damaged_pages_is_refused_before_any_write(tmp_path):
    path = _filled(tmp_path / "r.sqlite", submissions=3)
    _damage_pages(path)
    before = _digest(path)
    with pytest.raises(StoreError, match="damaged"):
        Store(path)
    assert _digest(path) == before


def test_file_deleted_while_open_is_not_silently_written(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    with Store(path) as s:
        path.unlink()
        with pytest.raises(StoreError, match="deleted or replaced"):
            s.record_runs(s.submission_id(_record("new")), [(_key(), _result())])
    assert not path.exists()


def test_directory_that_cannot_be_made_is_one_error(tmp_path):
    (tmp_path / "plain-file").write_text("x")
    with pytest.raises(StoreError, match="cannot create the directory"):
        Store(tmp_path / "plain-file" / "r.sqlite")


def test_directory_as_results_file_is_refused(tmp_path):
    with pytest.raises(StoreError, match="is a directory"):
        Store(tmp_path)


def test_failed_open_leaves_no_temporary_file(tmp_path):
    (tmp_path / "junk.sqlite").write_bytes(b"junk" * 1000)
    with pytest.raises(StoreError):
        Store(tmp_path / "junk.sqlite")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.sqlite"]


# -- evaluate on a damaged or locked file (issue 18) -----------------------------------------

EVALUATE = (
    "evaluate",
    str(EXAMPLES / "random_agent.py"),
    *("--layouts", "cramped_room", "--partners", "idle/*", "--episodes", "2"),
)


def test_evaluate_on_a_corrupt_file_prints_one_line_exits_2_and_leaves_it(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    path.write_bytes(b"\0" * 16 + path.read_bytes()[16:])  # the header destroyed
    before = _digest(path)
    line = _one_line_error(_ahtbench(*EVALUATE, "--db", str(path)))
    assert str(path) in line and "damaged" in line
    assert _digest(path) == before


HOLD_LOCK = """
import sqlite3, sys
con = sqlite3.connect(sys.argv[1], isolation_level=None)
con.execute("BEGIN EXCLUSIVE")
print("locked", flush=True)
sys.stdin.read()
"""


def test_evaluate_on_a_locked_file_prints_one_line_exits_2_and_leaves_it(tmp_path, monkeypatch):
    path = _filled(tmp_path / "r.sqlite")
    before = _digest(path)
    # another process in the middle of a transaction (e.g. the sqlite3 shell)
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        monkeypatch.setenv(TIMEOUT_ENV, "1")
        line = _one_line_error(_ahtbench(*EVALUATE, "--db", str(path)))
    finally:
        holder.communicate("", timeout=30)
    assert str(path) in line and "locked" in line
    assert f"write lock held by pid {holder.pid} (" in line or not Path("/proc/locks").exists()
    assert _digest(path) == before


# -- store check and store backup --------------------------------------------------------------


def test_store_check_reports_ok_and_counts(tmp_path):
    path = _filled(tmp_path / "r.sqlite", submissions=2)
    proc = _ahtbench("store", "check", "--db", str(path))
    assert proc.returncode == 0, proc.stderr
    assert "2 submissions" in proc.stdout and "4 runs done" in proc.stdout
    assert "12 episodes" in proc.stdout and "integrity: ok" in proc.stdout


def test_store_check_lists_problems_and_exits_1(tmp_path):
    path = _filled(tmp_path / "r.sqlite", submissions=3)
    _damage_pages(path)
    before = _digest(path)
    proc = _ahtbench("store", "check", "--db", str(path))
    assert proc.returncode in (1, 2) and "Traceback" not in proc.stdout + proc.stderr
    assert "problem" in proc.stdout or "damaged" in proc.stderr
    assert _digest(path) == before


def test_store_check_of_a_missing_file_is_one_line(tmp_path):
    assert "does not exist" in _one_line_error(
        _ahtbench("store", "check", "--db", str(tmp_path / "none.sqlite"))
    )


def test_backup_holds_every_row(tmp_path):
    from ahtbench.store.maintenance import backup

    path = _filled(tmp_path / "r.sqlite", submissions=2)
    backup(path, tmp_path / "copy.sqlite")
    with Store(path, readonly=True) as a, Store(tmp_path / "copy.sqlite", readonly=True) as b:
        assert a.episodes().equals(b.episodes()) and b.integrity() == "ok"


def test_backup_while_a_writer_is_mid_transaction_holds_only_committed_rows(tmp_path):
    from ahtbench.store.maintenance import backup

    path = _filled(tmp_path / "r.sqlite")
    writer = Store(path)
    with writer.write() as db:
        db.execute(
            "INSERT INTO submissions (name, kind, path, sha256, fingerprint, inputs, "
            "ahtbench_version, partner_set_version, created) "
            "VALUES ('uncommitted', 'python', '/x', 'a', 'f', '{}', '0', 'x', '2025')"
        )
        report = backup(path, tmp_path / "copy.sqlite")
    writer.close()
    assert report.submissions == 1 and report.ok


def test_backup_never_overwrites_an_existing_file(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    out = tmp_path / "existing.sqlite"
    out.write_text("precious")
    line = _one_line_error(_ahtbench("store", "backup", "--db", str(path), str(out)))
    assert "already exists" in line and out.read_text() == "precious"


def test_store_backup_command_writes_a_checked_copy(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    proc = _ahtbench("store", "backup", "--db", str(path), str(tmp_path / "copy.sqlite"))
    assert proc.returncode == 0 and "integrity ok" in proc.stdout, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.sqlite", "r.sqlite"]


def test_file_overwritten_while_open_is_reported_not_written(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    with Store(path) as s:
        with open(path, "r+b") as f:
            f.write(bytes(100))  # what a hostile submission outside bwrap could do
        with pytest.raises(StoreError, match="overwritten while ahtbench was using it"):
            s.record_runs(s.submission_id(_record("new")), [(_key(), _result())])


ZEROING_AGENT = """
import numpy as np


class Agent:
    def __init__(self, layout):
        self.steps = 0

    def reset(self, n_games, seed):
        pass

    def act(self, obs):
        self.steps += 1
        if self.steps == 20:
            with open({path!r}, "r+b") as f:
                f.write(bytes(4096))
            raise RuntimeError("wrote zeros over the results file")
        return np.full(len(obs), 4)
"""


def test_submission_that_zeroes_the_store_outside_bwrap_gives_one_line(tmp_path):
    path = _filled(tmp_path / "r.sqlite")
    agent = tmp_path / "agents" / "zeroing.py"
    agent.parent.mkdir()
    agent.write_text(ZEROING_AGENT.format(path=str(path)))
    args = ("evaluate", str(agent), *EVALUATE[2:], "--isolation", "process", "--db", str(path))
    line = _one_line_error(_ahtbench(*args))
    assert str(path) in line and "overwritten" in line


def test_store_check_of_an_older_file_names_its_version_and_leaves_it(tmp_path):
    path = _version_2_file(tmp_path / "old.sqlite")
    before = _digest(path)
    proc = _ahtbench("store", "check", "--db", str(path))
    assert proc.returncode == 0, proc.stderr
    assert "schema version 2" in proc.stdout and "1 submissions" in proc.stdout
    assert _digest(path) == before
