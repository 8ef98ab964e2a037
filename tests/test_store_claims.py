"""Claims on shared reference work: one process computes a missing pair, the others wait for it
or use it, and a killed claimant's claim is free at once."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ahtbench.store import RunKey, RunResult, Store, SubmissionRecord
from ahtbench.store.claims import DONE, FREE, MINE, TAKEN, Claimant, PairClaim, _process_started

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "agents" / "examples"


def _record(name="reference:test"):
    return SubmissionRecord(name, "reference", "x:y", "a" * 64, {}, "0.1.0", "fake-1", True)


def _pair(sid, partner="idle/cramped_room-v1"):
    return PairClaim(sid, partner, "cramped_room", 7, 3)


def _runs(key: PairClaim):
    result = RunResult(np.zeros(3), np.zeros(3), np.zeros(3), "2025-01-01T00:00:00", 1.0, 0.0)
    return [
        (RunKey(key.partner_id, "floor", key.layout, seat, key.seed, key.episodes), result)
        for seat in (0, 1)
    ]


@pytest.fixture
def other_process():
    """A live process standing in for a second evaluator."""
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    deadline = time.monotonic() + 10
    while not _process_started(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.01)
    yield proc
    proc.kill()
    proc.wait()


def _as(store: Store, proc) -> Store:
    store.me = Claimant(store.me.host, proc.pid, _process_started(proc.pid))
    return store


@pytest.fixture
def two(tmp_path, other_process):
    """(this process's store, the other process's store) on one file, and a reference id."""
    mine = Store(tmp_path / "r.sqlite")
    theirs = _as(Store(tmp_path / "r.sqlite"), other_process)
    yield mine, theirs, mine.submission_id(_record())
    theirs.db.close()  # not close(): that would give up the other process's claims
    mine.close()


def test_first_claim_of_a_pair_is_mine(tmp_path):
    with Store(tmp_path / "r.sqlite") as s:
        assert s.claim_pairs([_pair(s.submission_id(_record()))], "test") == [MINE]


def test_pair_claimed_by_a_live_process_is_taken(two):
    mine, theirs, sid = two
    theirs.claim_pairs([_pair(sid)], "computes it")
    assert mine.claim_pairs([_pair(sid)], "test") == [TAKEN]


def test_claim_of_a_killed_process_is_free_at_once(two, other_process):
    mine, theirs, sid = two
    theirs.claim_pairs([_pair(sid)], "computes it")
    other_process.kill()
    other_process.wait()
    assert mine.pair_states([_pair(sid)]) == [FREE]
    assert mine.claim_pairs([_pair(sid)], "test") == [MINE]


def test_claim_whose_lease_ran_out_is_free(two):
    mine, theirs, sid = two
    theirs.claim_pairs([_pair(sid)], "computes it", lease_s=-1.0)
    assert mine.pair_states([_pair(sid)]) == [FREE]


def test_claim_of_a_reused_pid_is_free(two, other_process):
    mine, theirs, sid = two
    theirs.me = Claimant(theirs.me.host, other_process.pid, "1")  # another start time
    theirs.claim_pairs([_pair(sid)], "computes it")
    assert mine.pair_states([_pair(sid)]) == [FREE]


def test_stored_pair_is_done_and_its_claim_ends(two):
    mine, theirs, sid = two
    theirs.claim_pairs([_pair(sid)], "computes it")
    theirs.record_runs(sid, _runs(_pair(sid)))
    assert mine.claim_pairs([_pair(sid)], "test") == [DONE]
    assert mine.db.execute("SELECT COUNT(*) FROM claims").fetchone()[0] == 0


def test_storing_renews_the_claimants_other_claims(two):
    mine, theirs, sid = two
    theirs.claim_pairs([_pair(sid, "random/cramped_room-v1")], "computes it", lease_s=0.5)
    time.sleep(0.6)
    theirs.record_runs(sid, _runs(_pair(sid)))  # another pair: renews the lease
    assert mine.pair_states([_pair(sid, "random/cramped_room-v1")]) == [TAKEN]


def test_closing_a_store_gives_up_its_unstored_claims(tmp_path):
    path = tmp_path / "r.sqlite"
    with Store(path) as s:
        sid = s.submission_id(_record())
        s.claim_pairs([_pair(sid)], "test")
    with Store(path) as s:
        assert s.db.execute("SELECT COUNT(*) FROM claims").fetchone()[0] == 0


def test_holders_name_the_claimants_pid_and_activity(two, other_process):
    mine, theirs, sid = two
    theirs.claim_pairs([_pair(sid)], "computes reference:test on cramped_room")
    assert mine.holders() == (
        f"ahtbench processes on it: pid {other_process.pid} computes reference:test on cramped_room"
    )


# -- whole evaluations in separate processes --------------------------------------------------

SCRIPT = """
import sys
from ahtbench.evaluate import EvalConfig, PartnerSet, Reference, evaluate
refs = (Reference("reference:slow", "tests.fixtures.slow_reference:make"),)
config = EvalConfig(path=sys.argv[1], db=sys.argv[2], layouts=("cramped_room",),
                    partners="[ir]*", episodes=2, name=sys.argv[3])
evaluate(config, PartnerSet("tests.fixtures.fake_partners"), references=refs)
"""


def _evaluation(db: Path, log: Path, name: str, delay: float = 0.0) -> subprocess.Popen:
    env = os.environ | {
        "AHTBENCH_TEST_REFERENCE_LOG": str(log),
        "AHTBENCH_TEST_REFERENCE_DELAY": str(delay),
    }
    return subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(EXAMPLES / "random_agent.py"), str(db), name],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _runs_of(db: Path, name: str) -> int:
    with Store(db, readonly=True) as s:
        runs = s.runs()
        subs = s.submissions()
    ids = set(subs[subs["name"] == name]["id"])
    return int(runs[runs["status"] == "done"]["submission_id"].isin(ids).sum())


def _slow_reference_runs(db: Path) -> int:
    return _runs_of(db, "reference:slow")


def test_concurrent_evaluations_make_the_reference_once(tmp_path):
    db, log = tmp_path / "r.sqlite", tmp_path / "made.log"
    procs = [_evaluation(db, log, f"agent{i}", delay=1.0) for i in range(3)]
    outputs = [p.communicate(timeout=180)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], outputs
    assert len(log.read_text().splitlines()) == 1
    assert _slow_reference_runs(db) == 4  # 2 partners x 2 seats


def test_waiting_evaluation_takes_over_from_a_killed_claimant(tmp_path):
    db, log = tmp_path / "r.sqlite", tmp_path / "made.log"
    claimant = _evaluation(db, log, "first", delay=300.0)
    deadline = time.monotonic() + 120
    while not (log.exists() and log.read_text()):  # it holds the claim and computes
        assert claimant.poll() is None and time.monotonic() < deadline, claimant.stdout.read()
        time.sleep(0.05)
    waiter = _evaluation(db, log, "second")
    while _runs_of(db, "second") < 4:  # its own pairs stored: it now waits for the reference
        assert waiter.poll() is None and time.monotonic() < deadline, waiter.stdout.read()
        time.sleep(0.05)
    time.sleep(0.5)
    assert waiter.poll() is None, waiter.stdout.read()
    assert len(log.read_text().splitlines()) == 1  # the waiter did not compute it meanwhile
    claimant.kill()
    claimant.wait()
    out = waiter.communicate(timeout=120)[0]
    assert waiter.returncode == 0, out
    assert len(log.read_text().splitlines()) == 2  # the killed try and the waiter's
    assert _slow_reference_runs(db) == 4
