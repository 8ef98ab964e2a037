"""The SQLite results store: schema versions, one transaction per run, resumable keys."""

import sqlite3
from dataclasses import replace

import numpy as np
import pytest

from ahtbench.store import RunKey, RunResult, Store, StoreError, SubmissionRecord
from ahtbench.store import schema as store_module


def _record(name="agent", sha="a" * 64, inputs=None, reference=False):
    return SubmissionRecord(
        name=name,
        kind="python",
        path=f"/x/{name}.py",
        sha256=sha,
        inputs=inputs or {},
        ahtbench_version="0.1.0",
        partner_set_version="fake-1",
        is_reference=reference,
    )


def _key(partner="idle/cramped_room-v1", seat=0, episodes=3):
    return RunKey(partner, "floor", "cramped_room", seat, 1234, episodes)


def _result(n=3, value=20.0):
    return RunResult(np.full(n, value), np.zeros(n), np.ones(n), "2025-01-01T00:00:00", 1.0, 0.5)


@pytest.fixture
def db(tmp_path):
    with Store(tmp_path / "r.sqlite") as s:
        yield s


def test_new_store_has_current_schema_version(db):
    assert db.db.execute("PRAGMA user_version").fetchone()[0] == store_module.SCHEMA_VERSION


def test_store_uses_write_ahead_logging(db):
    assert db.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_same_submission_record_gets_the_same_id(db):
    assert db.submission_id(_record()) == db.submission_id(_record())


def test_changed_input_file_makes_a_new_submission(db):
    assert db.submission_id(_record(inputs={"w.pt": "1"})) != db.submission_id(
        _record(inputs={"w.pt": "2"})
    )


def test_recorded_run_is_finished(db):
    sid = db.submission_id(_record())
    db.record_run(sid, _key(), _result())
    assert db.finished(sid) == {_key()}


def test_recorded_episodes_come_back_in_order(db):
    sid = db.submission_id(_record())
    db.record_run(sid, _key(), replace(_result(), returns=np.array([0.0, 40, 20])))
    df = db.episodes([sid])
    assert df["return"].tolist() == [0.0, 40.0, 20.0] and df["soups"].tolist() == [0, 2, 1]


def test_runs_that_fail_midway_store_nothing(db, monkeypatch):
    sid = db.submission_id(_record())
    insert = Store._insert_run
    calls = []

    def insert_then_fail(self, *args):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk gone")
        insert(self, *args)

    monkeypatch.setattr(Store, "_insert_run", insert_then_fail)
    with pytest.raises(RuntimeError):
        db.record_runs(sid, [(_key(seat=0), _result()), (_key(seat=1), _result())])
    assert db.finished(sid) == set() and len(db.episodes()) == 0


def test_same_key_twice_in_one_call_is_refused_before_writing(db):
    sid = db.submission_id(_record())
    with pytest.raises(ValueError, match="twice"):
        db.record_runs(sid, [(_key(), _result()), (_key(), _result())])
    assert db.finished(sid) == set()


def test_run_stored_again_keeps_the_first_copy(db):
    sid = db.submission_id(_record())
    db.record_run(sid, _key(), _result(value=20.0))
    assert db.record_runs(sid, [(_key(), _result(value=40.0))]) == 0
    assert db.episodes([sid])["return"].tolist() == [20.0] * 3


def test_result_of_wrong_length_is_refused_before_writing(db):
    sid = db.submission_id(_record())
    with pytest.raises(ValueError):
        db.record_run(sid, _key(episodes=4), _result(n=3))


def test_failed_run_is_not_finished(db):
    sid = db.submission_id(_record())
    db.record_failure(sid, _key(), "act() raised", "2025-01-01T00:00:00", 0.1)
    assert db.finished(sid) == set()


def test_finished_run_replaces_an_earlier_failure(db):
    sid = db.submission_id(_record())
    db.record_failure(sid, _key(), "act() raised", "2025-01-01T00:00:00", 0.1)
    db.record_run(sid, _key(), _result())
    assert db.runs(sid)["status"].tolist() == ["done"]


def test_failure_never_replaces_a_finished_run(db):
    sid = db.submission_id(_record())
    db.record_run(sid, _key(), _result())
    db.record_failure(sid, _key(), "act() raised", "2025-01-01T00:00:00", 0.1)
    assert db.runs(sid)["status"].tolist() == ["done"] and len(db.episodes([sid])) == 3


def test_store_from_a_newer_ahtbench_is_refused(tmp_path):
    path = tmp_path / "new.sqlite"
    con = sqlite3.connect(path)
    con.execute(f"PRAGMA user_version = {store_module.SCHEMA_VERSION + 1}")
    con.close()
    with pytest.raises(StoreError, match="newer"):
        Store(path)


def test_file_that_is_not_sqlite_is_refused(tmp_path):
    path = tmp_path / "junk.sqlite"
    path.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="not an ahtbench results file"):
        Store(path)


def test_migration_upgrades_an_old_file_and_keeps_its_runs(tmp_path, monkeypatch):
    path = tmp_path / "old.sqlite"
    with Store(path) as s:
        sid = s.submission_id(_record())
        s.record_run(sid, _key(), _result())
    new = store_module.SCHEMA_VERSION + 1
    monkeypatch.setattr(store_module, "SCHEMA_VERSION", new)
    monkeypatch.setitem(
        store_module.MIGRATIONS, new, "ALTER TABLE runs ADD COLUMN note TEXT DEFAULT ''"
    )
    with Store(path) as s:
        assert (s.db.execute("PRAGMA user_version").fetchone()[0], s.finished(sid)) == (
            new,
            {_key()},
        )


def test_failing_migration_leaves_the_file_at_its_old_version(tmp_path, monkeypatch):
    path = tmp_path / "old.sqlite"
    Store(path).close()
    new = store_module.SCHEMA_VERSION + 1
    monkeypatch.setattr(store_module, "SCHEMA_VERSION", new)
    monkeypatch.setitem(store_module.MIGRATIONS, new, "ALTER TABLE no_such_table ADD COLUMN x")
    with pytest.raises(StoreError, match="no such table"):
        Store(path)
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA user_version").fetchone()[0] == new - 1


def test_fresh_store_passes_integrity_check(db):
    assert db.integrity() == "ok"


def test_version_1_file_upgrades_to_packed_episodes_keeping_every_episode(tmp_path):
    path = tmp_path / "v1.sqlite"
    with Store(tmp_path / "current.sqlite") as s:
        sid = s.submission_id(_record())
        s.record_run(sid, _key(), replace(_result(), returns=np.array([0.0, 40, 20])))
        s.record_run(sid, _key(seat=1), _result())
        before = s.episodes().to_dict("records")
    _write_version_1_copy(tmp_path / "current.sqlite", path)
    with Store(path) as s:
        assert s.db.execute("PRAGMA user_version").fetchone()[0] == store_module.SCHEMA_VERSION
        assert s.episodes().to_dict("records") == before and len(before) == 6
        tables = {row[0] for row in s.db.execute("SELECT name FROM sqlite_master")}
        assert "episodes" not in tables and "run_episodes" in tables
        assert s.integrity() == "ok"


def test_a_read_only_store_reads_an_older_files_episodes_and_leaves_it_as_it_is(tmp_path):
    with Store(tmp_path / "current.sqlite") as s:
        s.record_run(s.submission_id(_record()), _key(), _result())
        before = s.episodes().to_dict("records")
    old = tmp_path / "v1.sqlite"
    _write_version_1_copy(tmp_path / "current.sqlite", old)
    data = old.read_bytes()
    with Store(old, readonly=True) as s:
        assert s.episodes().to_dict("records") == before and s.file_version == 1
    assert old.read_bytes() == data


def test_packed_episodes_are_smaller_than_a_row_per_episode(tmp_path):
    # what version 4 is for: the bundled file's episodes took 7.3 MB as rows
    rng = np.random.default_rng(0)
    result = replace(
        _result(n=100),
        returns=20.0 * rng.integers(0, 12, 100),
        shaped=rng.integers(0, 200, 100).astype(float),
        partner_shaped=rng.integers(0, 200, 100).astype(float),
    )
    with Store(tmp_path / "current.sqlite") as s:
        sid = s.submission_id(_record())
        for seat in (0, 1):
            for seed in range(50):
                key = RunKey("idle/cramped_room-v1", "floor", "cramped_room", seat, seed, 100)
                s.record_run(sid, key, result)
    _write_version_1_copy(tmp_path / "current.sqlite", tmp_path / "v1.sqlite")
    rows, packed = (
        _table_bytes(tmp_path / name, table)
        for name, table in [
            ("v1.sqlite", "episodes"),
            ("current.sqlite", "run_episodes"),
        ]
    )
    assert packed < rows / 2


def _table_bytes(path, table):
    con = sqlite3.connect(path)
    try:
        return con.execute("SELECT SUM(pgsize) FROM dbstat WHERE name = ?", (table,)).fetchone()[0]
    finally:
        con.close()


def _write_version_1_copy(source, path):
    """`path`: a version 1 file holding `source`'s rows (as an ahtbench of that version wrote)."""
    con = sqlite3.connect(path, isolation_level=None)
    con.executescript(store_module.MIGRATIONS[1] + "; PRAGMA user_version = 1;")
    con.execute("ATTACH ? AS src", (str(source),))
    for table in ("submissions", "runs"):
        con.execute(f"INSERT INTO {table} SELECT * FROM src.{table}")
    con.execute("DETACH src")
    with Store(source, readonly=True) as s:
        episodes = s.episodes()
    run_ids = {
        tuple(key): run_id
        for run_id, *key in con.execute(
            "SELECT id, submission_id, partner_id, layout, seat, seed, episodes FROM runs"
        )
    }
    con.executemany(
        "INSERT INTO episodes VALUES (?, ?, ?, ?, ?, ?)",
        [
            (
                run_ids[(e.submission_id, e.partner_id, e.layout, e.seat, e.seed, e.episodes)],
                e.episode,
                e["return"],
                e.soups,
                e.shaped,
                e.partner_shaped,
            )
            for _, e in episodes.iterrows()
        ],
    )
    con.close()


def test_fingerprint_without_an_agent_seed_is_the_one_stored_before_agent_seeds():
    import hashlib
    import json

    record = _record(inputs={"/x/w.pt": "b" * 64})
    blob = json.dumps([record.sha256, sorted(record.inputs.items())]).encode()
    assert record.fingerprint == hashlib.sha256(blob).hexdigest()


def test_each_agent_seed_of_one_file_is_a_submission_of_its_own():
    record = _record()
    prints = {replace(record, agent_seed=k).fingerprint for k in (None, 0, 1)}
    assert len(prints) == 3
