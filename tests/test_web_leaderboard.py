"""Games with people on the leaderboard: a "human" column with n and a CI where an entry has
such games, and no effect on any score, rank or task."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ahtbench import leaderboard as lb
from ahtbench.leaderboard import formats as fmt
from ahtbench.store import RunKey, RunResult, Store
from tests.test_leaderboard import _add

HUMAN_RETURNS = [40.0, 60.0, 80.0, 60.0, 100.0]


def _with_people(store: Store, sid: int) -> None:
    for i, ret in enumerate(HUMAN_RETURNS):
        key = RunKey("human:pilot", "human", "cramped_room", i % 2, 1000 + i, 1)
        r = np.array([ret])
        store.record_run(sid, key, RunResult(r, r / 2, r / 3, "2025-01-01T00:00:00", 60.0, 0.0))
    short = RunKey("human:pilot", "human-short", "cramped_room", 0, 2000, 1)
    r = np.array([500.0])
    store.record_run(sid, short, RunResult(r, r, r, "2025-01-01T00:00:00", 1.0, 0.0))
    left = RunKey("human:pilot", "human", "cramped_room", 1, 3000, 1)
    store.record_failure(sid, left, "incomplete: the client left", "2025-01-01T00:00:00", 1.0)


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    root = tmp_path_factory.mktemp("human")
    out = []
    for people in (False, True):
        path = root / f"results-{people}.sqlite"
        with Store(path) as s:
            _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
            sid = _add(s, "alpha", "/a/alpha.py", 120)
            _add(s, "beta", "/a/beta.py", 90)
            if people:
                _with_people(s, sid)
        out.append(lb.leaderboard(lb.load_results([path])))
    return out


def test_games_with_people_change_no_score_rank_or_task(boards):
    without, with_people = boards
    assert with_people.tasks == without.tasks
    for a, b in zip(without.rows, with_people.rows, strict=True):
        # repr: NaN scores (no floor rows here) compare equal as text
        assert repr((a.name, a.rank, a.overall, a.categories, a.episodes)) == repr(
            (b.name, b.rank, b.overall, b.categories, b.episodes)
        )
    assert replace(with_people.provenance, sources=()) == replace(without.provenance, sources=())


def test_an_entry_with_games_with_people_gets_n_mean_and_ci(boards):
    rows = {r.name: r for r in boards[1].rows}
    n, mean, low, high = rows["alpha"].human
    assert n == len(HUMAN_RETURNS)  # short and incomplete games left out
    assert mean == np.mean(HUMAN_RETURNS) and low <= mean <= high and low < high
    assert rows["beta"].human is None


def test_ranking_table_shows_the_human_column_only_where_such_games_exist(boards):
    without, with_people = (fmt.ranking_view(b) for b in boards)
    assert "human [95% CI] (n)" not in without.headers
    column = with_people.headers.index("human [95% CI] (n)")
    cells = {row[1].text: row[column].text for row in with_people.rows}
    assert cells["alpha"].startswith("68.0 [") and cells["alpha"].endswith("(5)")
    assert cells["beta"] == "-"


def test_games_with_people_in_another_file_join_the_entry_shown(tmp_path):
    evaluated, played = tmp_path / "bundled.sqlite", tmp_path / "mine.sqlite"
    with Store(evaluated) as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, "alpha", "/a/alpha.py", 120)
    with Store(played) as s:
        sid = _add(s, "alpha", "/a/alpha.py", 120, layouts=())  # the same agent, no evaluation
        _with_people(s, sid)
    board = lb.leaderboard(lb.load_results([evaluated, played]))
    rows = {r.name: r for r in board.rows}
    assert rows["alpha"].human[0] == len(HUMAN_RETURNS)
