"""Scores are computed at read time: a results file written before the floor reference existed
is re-scored with the new score by adding only the floor's runs, never replaying a submission."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from ahtbench import stats
from ahtbench.evaluate import EvalConfig, PartnerSet, evaluate
from ahtbench.evaluate.references import CHEF, FLOOR
from tests.stored_episodes import mean_returns

REPO = Path(__file__).resolve().parents[1]
FAKE = "tests.fixtures.fake_partners"


def _runs_per_submission(db: Path) -> dict[str, int]:
    con = sqlite3.connect(db)
    try:
        rows = con.execute(
            "SELECT s.name, COUNT(*) FROM runs r JOIN submissions s ON r.submission_id = s.id "
            "WHERE r.status = 'done' GROUP BY s.name"
        ).fetchall()
    finally:
        con.close()
    return dict(rows)


def _forget_the_floor(db: Path) -> None:
    """Make the file look as one written before the floor reference: no floor submission."""
    con = sqlite3.connect(db)
    try:
        con.execute("PRAGMA foreign_keys = ON")
        (sid,) = con.execute("SELECT id FROM submissions WHERE name = ?", (FLOOR.name,)).fetchone()
        con.execute("DELETE FROM claims WHERE submission_id = ?", (sid,))
        con.execute("DELETE FROM runs WHERE submission_id = ?", (sid,))
        con.execute("DELETE FROM submissions WHERE id = ?", (sid,))
        con.commit()
    finally:
        con.close()


def _task_means(db: Path, name: str) -> dict[str, float]:
    return mean_returns(
        db,
        "SELECT r.partner_id, e.data FROM run_episodes e JOIN runs r ON e.run_id = r.id "
        "JOIN submissions s ON r.submission_id = s.id WHERE s.name = ?",
        name,
    )


@pytest.fixture(scope="module")
def rescored(tmp_path_factory):
    db = tmp_path_factory.mktemp("rescore") / "results.sqlite"
    config = EvalConfig(
        path=str(REPO / "agents" / "examples" / "random_agent.py"),
        layouts=("cramped_room",),
        episodes=4,
        db=str(db),
    )
    partners = PartnerSet(FAKE)
    evaluate(config, partners, references=(CHEF,))
    _forget_the_floor(db)
    before = _runs_per_submission(db)
    again = evaluate(config, partners, references=(CHEF,))
    return db, before, again


def test_the_old_file_gets_only_the_floor_runs(rescored):
    db, before, again = rescored
    after = _runs_per_submission(db)
    assert FLOOR.name not in before and after.pop(FLOOR.name) == 6  # 3 partners x 2 seats
    assert after == before and again.skipped == len(again.pairs)


def test_the_old_submission_shows_the_new_score(rescored):
    db, _, again = rescored
    mine, chef = _task_means(db, "random_agent"), _task_means(db, CHEF.name)
    floor = _task_means(db, FLOOR.name)
    tasks = {t["partner_id"]: t for t in again.summary["tasks"]}
    informative = [p for p in tasks if chef[p] - floor[p] >= 20]
    assert informative, "the chef alone must make the idle partner informative"
    for p in informative:
        expected = (mine[p] - floor[p]) / (chef[p] - floor[p])
        assert tasks[p]["normalized"] == pytest.approx(expected)
        assert tasks[p]["floor_return"] == pytest.approx(floor[p])


def test_the_summary_states_the_score_and_names_the_uninformative_partners(rescored):
    db, _, again = rescored
    chef, floor = _task_means(db, CHEF.name), _task_means(db, FLOOR.name)
    summary = again.summary
    assert summary["normalizer"] == stats.SCORE_DEFINITION and summary["ci"] == stats.CI_PARTNERS
    left_out = {p for p in chef if chef[p] - floor[p] < stats.MIN_GAP}
    assert {u["partner_id"] for u in summary["uninformative"]} == left_out
    assert summary["overall"]["n_normalized"] == len(summary["tasks"]) - len(left_out)
