"""`ahtbench leaderboard --human`: agents' returns with people and paired differences."""

from __future__ import annotations

import numpy as np
import pytest

from ahtbench.cli import main
from ahtbench.errors import UserError
from ahtbench.store import Store, SubmissionRecord
from ahtbench.web.records import ensure_tables
from ahtbench.web.report import study_report

# participant -> (return with A, return with B); "p5" played A only
GAMES = {"p0": (100, 60), "p1": (80, 80), "p2": (120, 40), "p3": (60, 20), "p4": (100, 100)}


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "results.sqlite"
    with Store(path) as store:
        ensure_tables(store)
        sid = store.submission_id(SubmissionRecord("A", "python", "/a.py", "0" * 64, {}, "v", "p"))
        rows = [(p, "A", a) for p, (a, _) in GAMES.items()] + [
            (p, "B", b) for p, (_, b) in GAMES.items()
        ]
        rows += [("p5", "A", 0.0), ("p0", "A", 999.0, 40)]  # last: a 40-step practice game
        for i, (participant, agent, ret, *steps) in enumerate(rows):
            store.db.execute(
                "INSERT INTO human_games (study, participant, participant_index, game_index, "
                "submission_id, agent_name, agent_sha256, layout, human_seat, seed, agent_seed, "
                "steps, tick_s, initial_state, status, return, started) VALUES "
                "('pilot', ?, 0, 0, ?, ?, '', 'cramped_room', 0, ?, 0, ?, 0.15, x'', "
                "'complete', ?, '')",
                (participant, sid, agent, i, steps[0] if steps else 400, ret),
            )
        store.db.execute(
            "INSERT INTO human_games (study, participant, participant_index, game_index, "
            "submission_id, agent_name, agent_sha256, layout, human_seat, seed, agent_seed, "
            "steps, tick_s, initial_state, status, return, started) VALUES "
            "('pilot', 'p6', 0, 0, 1, 'B', '', 'cramped_room', 0, 99, 0, 400, 0.15, x'', "
            "'incomplete', 500, '')"
        )
    return path


def test_pair_difference_is_paired_within_participants(db):
    report = study_report([db], "pilot")
    ((a, b, diff),) = report.pairs
    expected = np.mean([x - y for x, y in GAMES.values()])
    assert (a, b, diff.n) == ("A", "B", len(GAMES)) and diff.diff == pytest.approx(expected)
    assert diff.diff_ci[0] < expected < diff.diff_ci[1]


def test_agent_rows_count_complete_full_length_games_only(db):
    agents = {a.name: a for a in study_report([db], "pilot").agents}
    assert (agents["A"].games, agents["A"].participants) == (6, 6)
    assert agents["A"].mean == pytest.approx(np.mean([100, 80, 120, 60, 100, 0]))
    assert (agents["B"].games, agents["B"].participants) == (5, 5)


def test_a_study_without_games_is_one_line(db):
    with pytest.raises(UserError, match="no complete games with people of study other"):
        study_report([db], "other")


def test_leaderboard_human_prints_the_report(db, capsys):
    assert main(["leaderboard", "--human", "pilot", "--db", str(db), "--format", "md"]) == 0
    text = capsys.readouterr().out
    assert "Games with people" in text and "| A - B | paired |" in text
