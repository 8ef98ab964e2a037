"""`ahtbench store prune`: superseded submissions go, every view of the file stays as it was."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ahtbench import __version__
from ahtbench import leaderboard as lb
from ahtbench.evaluate.train_fit import TRAIN_FIT_CATEGORY, TRAIN_FIT_KIND, train_fit_name
from ahtbench.leaderboard.prune import prune
from ahtbench.store import RunKey, RunResult, Store, SubmissionRecord
from ahtbench.store.claims import Claimant, PairClaim, _process_started, claim
from ahtbench.train.entries import ENTRIES
from ahtbench.web.records import HUMAN_CATEGORY

PSV = "1+test"
FIT = train_fit_name(ENTRIES["br8"], 0)


def _add(store, name, level, sha, psv=PSV, kind="python", runs=None):
    """A submission with 4 episodes at `level` on each (partner, category) of `runs`."""
    record = SubmissionRecord(
        name=name,
        kind=kind,
        path=f"/x/{name}.py",
        sha256=sha * 64,
        inputs={},
        ahtbench_version=__version__,
        partner_set_version=psv,
        is_reference=False,
    )
    sid = store.submission_id(record)
    rows = []
    for partner, category in runs or [("human-proxy/cramped_room-v1", "human-proxy")]:
        for seat in (0, 1):
            r = np.full(4, float(level))
            key = RunKey(partner, category, "cramped_room", seat, 0, 4)
            rows.append((key, RunResult(r, r, r, "2025-01-01T00:00:00", 1.0, 0.5)))
    store.record_runs(sid, rows)
    return sid


def _fit(partner):
    return [(partner, TRAIN_FIT_CATEGORY)]


@pytest.fixture
def db(tmp_path) -> tuple[Path, dict[str, int]]:
    path = tmp_path / "r.sqlite"
    with Store(path) as s:
        ids = {
            "old mine": _add(s, "mine", 40, "1"),
            "old other set": _add(s, "mine", 50, "2", psv="0"),
            "with people": _add(s, "mine", 45, "3", runs=[("human:study", HUMAN_CATEGORY)]),
            "mine": _add(s, "mine", 60, "4"),
            "newest other set": _add(s, "mine", 70, "5", psv="0"),
            "other": _add(s, "other", 80, "6"),
            # Train fit: the oldest shows partner b until the third one covers it too.
            "fit ab": _add(s, FIT, 1, "7", kind=TRAIN_FIT_KIND, runs=_fit("a") + _fit("b")),
            "fit a": _add(s, FIT, 2, "8", kind=TRAIN_FIT_KIND, runs=_fit("a")),
            "fit b": _add(s, FIT, 3, "9", kind=TRAIN_FIT_KIND, runs=_fit("b")),
            "fit a again": _add(s, FIT, 4, "a", kind=TRAIN_FIT_KIND, runs=_fit("a")),
        }
    return path, ids


def _views(path):
    out = []
    for versions in ((__version__, PSV), (__version__, "0")):
        results = lb.load_results([path], versions=versions)
        subs = [
            (s.uid, s.name, {k: v.tolist() for k, v in s.cells.items()})
            for s in results.submissions
        ]
        humans = [s.human.tolist() for s in results.submissions]
        fit = {k: {p: v.tolist() for p, v in d.items()} for k, d in results.train_fit.items()}
        out.append((subs, humans, fit))
    return out


def _names(path):
    with Store(path, readonly=True) as s:
        return sorted(s.submissions()["id"])


def test_prune_deletes_what_no_view_shows_and_every_view_reads_the_same(db):
    path, ids = db
    before = _views(path)
    report = prune(path)
    assert _views(path) == before
    gone = {"old mine", "old other set", "fit ab", "fit a"}
    assert sorted(int(line.split()[0]) for line in report.submissions) == sorted(
        ids[k] for k in gone
    )
    assert _names(path) == sorted(v for k, v in ids.items() if k not in gone)
    assert report.runs == 2 + 2 + 4 + 2
    with Store(path, readonly=True) as s:
        orphans = s.db.execute(
            "SELECT COUNT(*) FROM run_episodes WHERE run_id NOT IN (SELECT id FROM runs)"
        ).fetchone()[0]
    assert orphans == 0
    assert prune(path).submissions == ()  # nothing left to prune


def test_dry_run_lists_the_same_and_changes_nothing(db):
    path, ids = db
    data = path.read_bytes()
    report = prune(path, dry_run=True)
    assert len(report.submissions) == 4 and path.read_bytes() == data


def test_a_submission_an_evaluation_works_on_is_kept(db):
    path, ids = db
    worker = subprocess.Popen(["sleep", "60"])  # the evaluating process, alive
    try:
        me = Claimant.current()
        other = Claimant(me.host, worker.pid, _process_started(worker.pid))
        with Store(path) as s, s.write() as conn:
            key = PairClaim(ids["old mine"], "chef/cramped_room-v1", "cramped_room", 0, 4)
            claim(conn, key, other, "evaluating")
        report = prune(path)
    finally:
        worker.kill()
        worker.wait()
    assert f"{ids['old mine']} mine" not in report.submissions
    assert ids["old mine"] in _names(path) and len(report.submissions) == 3


def test_cli_prunes_and_refuses_a_missing_file_in_one_line(db, tmp_path):
    path, _ = db
    cmd = [sys.executable, "-m", "ahtbench", "store", "prune", "--db"]
    done = subprocess.run([*cmd, str(path)], capture_output=True, text=True)
    assert done.returncode == 0 and "deleted 4 superseded submissions (10 runs)" in done.stdout
    missing = subprocess.run([*cmd, str(tmp_path / "no.sqlite")], capture_output=True, text=True)
    assert missing.returncode != 0 and "Traceback" not in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "no.sqlite").exists()
