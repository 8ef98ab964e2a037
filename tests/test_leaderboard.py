"""The leaderboard: rankings, paper-style table, comparisons and every output format, checked
against numbers computed straight from the results store; the bundled leaderboard is in sync."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import re
import shutil
import sqlite3
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from ahtbench import __version__, cli, stats
from ahtbench import leaderboard as lb
from ahtbench.errors import UserError
from ahtbench.evaluate import EvalConfig, PartnerSet, Reference, _reference_returns, evaluate
from ahtbench.evaluate.references import CHEF, FLOOR, floor_returns
from ahtbench.hashing import sha256_file
from ahtbench.leaderboard import formats as fmt
from ahtbench.leaderboard import plots
from ahtbench.store import RunKey, RunResult, Store, SubmissionRecord
from ahtbench.train.entries import ENTRIES
from tests import doc_pages
from tests.stored_episodes import episode_rows, mean_returns

REPO = Path(__file__).resolve().parents[1]
FAKE = "tests.fixtures.fake_partners"
CHEAP_REFERENCES = (Reference("reference:circling", "tests.fixtures.fake_partners:CirclingAgent"),)
# The newcomer's flow needs informative partners: the chef cooks alone where nobody else does.
FLOW_REFERENCES = (CHEF,)
PSV = "1+test"
LAYOUTS = ("cramped_room", "coordination_ring")
PARTNERS = (  # (family, category): one proxy human, two others
    ("human-proxy", "human-proxy"),
    ("chef-slowed-0.5", "slowed"),
    ("chef-onion-only", "biased"),
)
N = 6  # episodes per partner, layout and seat


# -- a synthetic results store -----------------------------------------------------------------


def _add(
    store: Store,
    name: str,
    path: str,
    level: float,
    layouts=LAYOUTS,
    reference: bool = False,
    psv: str = PSV,
    sha: str | None = None,
    seed: int = 0,
    episodes: int = N,
    scales: dict[str, float] | None = None,
) -> int:
    """A submission whose returns are about `level` (times `scales[category]`, default 1, or
    0.5 for biased partners), on every partner of `layouts`."""
    rng = np.random.default_rng(abs(hash((name, sha, level))) % 2**32)
    record = SubmissionRecord(
        name=name,
        kind="reference" if reference else "python",
        path=path,
        sha256=sha or name.encode().hex().ljust(64, "0")[:64],
        inputs={},
        ahtbench_version=__version__,
        partner_set_version=psv,
        is_reference=reference,
    )
    sid = store.submission_id(record)
    runs = []
    for layout in layouts:
        for family, category in PARTNERS:
            scale = (scales or {}).get(category, 1.0 if category != "biased" else 0.5)
            for seat in (0, 1):
                r = 20.0 * np.rint(rng.normal(level * scale, 25, episodes).clip(0) / 20)
                key = RunKey(f"{family}/{layout}-v1", category, layout, seat, seed, episodes)
                runs.append((key, RunResult(r, r / 2, r / 3, "2025-01-01T00:00:00", 1.0, 0.5)))
    store.record_runs(sid, runs)
    return sid


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("lb") / "results.sqlite"
    with Store(path) as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        # The floor: 40 alone with most partners, and more than the chef with the biased ones,
        # which so cannot tell agents apart (uninformative).
        _add(s, FLOOR.name, FLOOR.factory, 40, reference=True, scales={"biased": 4.0})
        _add(s, "SP", "/repo/agents/reference/sp.py", 90)
        _add(s, "mine", "/home/me/my_agent.py", 40, sha="1" * 64)  # superseded below
        _add(s, "BR(8)", "/repo/agents/reference/br8.py", 120)
        _add(s, "BR(16)", "/home/me/impostor.py", 200)  # an entry's label, not its file
        _add(s, "partial", "/home/me/partial.py", 150, layouts=("cramped_room",))
        _add(s, "mine", "/home/me/my_agent.py", 60, sha="2" * 64)
        _add(s, "old-set", "/home/me/old.py", 100, psv="0")
    return path


@pytest.fixture(scope="module")
def results(db) -> lb.Results:
    return lb.load_results([db])


@pytest.fixture(scope="module")
def board(results) -> lb.Leaderboard:
    return lb.leaderboard(results)


def _sql(db: Path, query: str, *params):
    con = sqlite3.connect(db)
    try:
        return con.execute(query, params).fetchall()
    finally:
        con.close()


def _newest_id(db: Path, name: str) -> int:
    return _sql(db, "SELECT MAX(id) FROM submissions WHERE name = ?", name)[0][0]


def _cell_means(db: Path, sid: int) -> dict[tuple[str, str, int], float]:
    return mean_returns(
        db,
        "SELECT r.layout, r.partner_id, r.seat, e.data FROM run_episodes e "
        "JOIN runs r ON e.run_id = r.id WHERE r.submission_id = ? AND r.status = 'done'",
        sid,
    )


def _task_means(db: Path, sid: int) -> dict[tuple[str, str], float]:
    cells = _cell_means(db, sid)
    return {
        (lay, pid): (cells[(lay, pid, 0)] + cells[(lay, pid, 1)]) / 2
        for lay, pid, seat in cells
        if seat == 0
    }


def _sql_normalized(db: Path, name: str, keep=lambda task: True) -> float:
    """Mean over informative tasks of (task mean - floor's) / (chef's - floor's), from SQL."""
    mine = _task_means(db, _newest_id(db, name))
    chef = _task_means(db, _newest_id(db, "reference:chef"))
    floor = _task_means(db, _newest_id(db, FLOOR.name))
    scores = [
        (m - floor[t]) / (chef[t] - floor[t])
        for t, m in mine.items()
        if keep(t) and chef[t] - floor[t] >= 20
    ]
    return float(np.mean(scores)) if scores else float("nan")


def _row(board: lb.Leaderboard, name: str) -> lb.Row:
    return next(r for r in board.rows if r.name == name)


# -- which submissions, in which order ---------------------------------------------------------


def test_rows_are_ordered_by_overall_normalized_score(board):
    ranked = [r for r in board.rows if r.rank is not None]
    scores = [r.overall.normalized for r in ranked]
    assert scores == sorted(scores, reverse=True) and [r.rank for r in ranked] == [1, 2, 3, 4, 5]


def test_reference_entries_are_recognised_by_label_and_file(board):
    roles = {r.name: r.submission.role for r in board.rows}
    assert roles["SP"] == roles["BR(8)"] == lb.REFERENCE and roles["BR(16)"] == lb.SUBMISSION


def test_normalizers_are_not_ranked(board):
    assert "reference:chef" not in {r.name for r in board.rows}
    assert board.provenance.normalizers == ("reference:chef",)


def test_the_floor_reference_is_a_floor_row_not_a_normalizer(board):
    assert _row(board, FLOOR.name).submission.role == lb.FLOOR_ROLE
    assert board.provenance.floor == FLOOR.name


def test_the_floor_scores_zero_on_every_informative_partner(board):
    row = _row(board, FLOOR.name)
    assert row.overall.normalized == pytest.approx(0.0, abs=1e-9)
    assert all(s == pytest.approx(0.0, abs=1e-9) for _, s in row.tasks.values() if np.isfinite(s))


def test_the_random_example_is_a_floor_row_under_any_name(tmp_path):
    path = tmp_path / "r.sqlite"
    with Store(path) as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, "my random", "/x/random_agent.py", 20, sha=sha256_file(lb.RANDOM_AGENT))
        _add(s, "other", "/x/random_agent.py", 20, sha="3" * 64)  # edited: not the example
    roles = {s.name: s.role for s in lb.load_results([path]).submissions}
    assert roles["my random"] == lb.FLOOR_ROLE and roles["other"] == lb.SUBMISSION


def test_uninformative_partners_are_left_out_and_named(board):
    left_out = {(t.layout, t.partner_id) for t in board.uninformative}
    assert left_out == {(lay, f"chef-onion-only/{lay}-v1") for lay in LAYOUTS}
    sp = _row(board, "SP")
    assert sp.overall.n_tasks == 6 and sp.overall.n_normalized == 4
    assert np.isnan(sp.categories["biased"].normalized)
    note = fmt.uninformative_text(board)
    assert note.startswith("Left out of normalized scores: 2 of 6 partners")
    assert all(pid in note for _, pid in left_out)


def test_the_ranking_notes_define_the_score_and_name_the_left_out_partners(board):
    notes = fmt.ranking_view(board).notes
    assert stats.SCORE_DEFINITION in notes[0] and "chef-onion-only/cramped_room-v1" in notes[1]


@pytest.mark.parametrize("ci", stats.CI_METHODS)
def test_either_ci_keeps_the_score_and_says_how_it_resamples(results, board, ci):
    other = lb.leaderboard(results, ci=ci)
    assert _row(other, "SP").overall.normalized == _row(board, "SP").overall.normalized
    assert other.provenance.ci == ci and fmt.CI_METHOD_TEXT[ci] in fmt.ranking_view(other).notes[0]


@pytest.mark.parametrize("category", ["human-proxy", "slowed"])
def test_category_normalized_score_equals_the_store(db, board, category):
    family = {c: f for f, c in PARTNERS}[category]
    expected = _sql_normalized(db, "BR(8)", lambda t: t[1].startswith(f"{family}/"))
    assert _row(board, "BR(8)").categories[category].normalized == pytest.approx(expected)


def test_layout_normalized_score_equals_the_store(db, board):
    expected = _sql_normalized(db, "SP", lambda t: t[0] == "coordination_ring")
    assert _row(board, "SP").layouts["coordination_ring"].normalized == pytest.approx(expected)


def test_overall_ci_contains_the_score(board):
    for r in board.rows:
        lo, hi = r.overall.normalized_ci
        assert lo <= r.overall.normalized <= hi


def test_episodes_equal_the_store(db, board):
    total = len(
        episode_rows(
            db,
            "SELECT e.data FROM run_episodes e JOIN runs r ON e.run_id = r.id "
            "WHERE r.submission_id = ?",
            _newest_id(db, "SP"),
        )
    )
    assert _row(board, "SP").episodes == total


def test_provenance_comes_from_the_store(db, board):
    newest = _sql(db, "SELECT MAX(finished) FROM runs")[0][0]
    p = board.provenance
    assert (p.ahtbench_version, p.partner_set_version, p.date) == (__version__, PSV, newest[:10])
    assert p.episodes_per_seat == (N,) and p.sources == ("results.sqlite",)


def test_evaluation_seed_is_recovered_from_the_run_seeds():
    from ahtbench.evaluate import game_seed

    runs = {("cramped_room", game_seed(7, "cramped_room")), ("counter_circuit", 12345)}
    assert lb.evaluation_seeds(runs) == ("7", f"{12345:#x}")


# -- agreement with the evaluator --------------------------------------------------------------


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """Synthetic SP and BR(8) entries on the fake partners, then a real evaluation of the random
    example into the same file: the newcomer's flow."""
    db = tmp_path_factory.mktemp("flow") / "results.sqlite"
    partners = PartnerSet(FAKE)
    config = EvalConfig(
        path=str(REPO / "agents" / "examples" / "random_agent.py"),
        layouts=("cramped_room",),
        episodes=4,
        db=str(db),
    )
    evaluation = evaluate(config, partners, references=FLOW_REFERENCES)
    ids = [s.id for s in partners.specs.values() if s.split == "held-out" and "cramped" in s.id]
    with Store(db) as s:
        for name, path, value in (("SP", "sp.py", 0.0), ("BR(8)", "br8.py", 200.0)):
            record = SubmissionRecord(
                name,
                "python",
                f"/r/{path}",
                name.encode().hex().ljust(64, "0"),
                {},
                __version__,
                partners.version,
            )
            sid = s.submission_id(record)
            kind = {p.id: p.category for p in partners.specs.values()}
            s.record_runs(
                sid,
                [
                    (
                        RunKey(pid, kind[pid], "cramped_room", seat, 1, 4),
                        RunResult(np.full(4, value), np.zeros(4), np.zeros(4), "t", 0.0, 0.0),
                    )
                    for pid in ids
                    for seat in (0, 1)
                ],
            )
    return db, evaluation, partners


def test_leaderboard_repeats_the_evaluation_summary_exactly(evaluated):
    db, evaluation, _ = evaluated
    row = _row(lb.leaderboard(lb.load_results([db])), "random_agent")
    summary = evaluation.summary["overall"]
    assert summary["n_normalized"] > 0
    assert row.overall.mean_return == summary["mean_return"]
    assert list(row.overall.mean_return_ci) == summary["mean_return_ci"]
    assert row.overall.normalized == summary["normalized"]
    assert list(row.overall.normalized_ci) == summary["normalized_ci"]


def test_normalizers_are_the_evaluators_reference_returns(evaluated):
    db, _, partners = evaluated
    with Store(db) as s:
        expected = _reference_returns(s, partners.version, FLOW_REFERENCES)
    got = lb.load_results([db]).reference_returns()
    assert {(pid, lay): v for (lay, pid), v in got.items()} == pytest.approx(expected)


def test_newcomer_is_ranked_among_the_reference_entries(evaluated):
    db, _, _ = evaluated
    code, out, _ = _cli(["--db", str(db)])
    ranked = [line.split()[1] for line in out.splitlines() if re.match(r"\s+\d\s", line)]
    assert code == 0 and ranked[0] == "BR(8)"
    assert sorted(ranked) == ["BR(8)", "SP", "random_agent", FLOOR.name]


def test_floors_are_the_evaluators_floor_returns(evaluated):
    db, _, partners = evaluated
    with Store(db) as s:
        expected = floor_returns(s, partners.version, FLOW_REFERENCES)
    got = lb.load_results([db]).floor_returns()
    assert expected and {(pid, lay): v for (lay, pid), v in got.items()} == pytest.approx(expected)


# -- merging results files ---------------------------------------------------------------------


def test_merged_files_count_a_shared_submission_once(db, tmp_path):
    other = tmp_path / "mine.sqlite"
    with Store(other) as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, "newcomer", "/home/you/agent.py", 70)
    merged = lb.load_results([db, other])
    names = [s.name for s in merged.submissions]
    assert names.count("reference:chef") == 1 and "newcomer" in names


def test_default_db_is_the_bundled_file_then_the_users(tmp_path, monkeypatch):
    bundled, user = tmp_path / "leaderboard" / "results.sqlite", tmp_path / "results.sqlite"
    monkeypatch.setattr(lb.results, "BUNDLED_DB", bundled)
    monkeypatch.setattr(lb.results, "USER_DB", user)
    bundled.parent.mkdir()
    bundled.write_bytes(b""), user.write_bytes(b"")
    assert lb.default_db_paths() == [bundled, user]


def test_default_db_without_any_results_file_is_a_user_error(tmp_path, monkeypatch):
    monkeypatch.setattr(lb.results, "BUNDLED_DB", tmp_path / "a.sqlite")
    monkeypatch.setattr(lb.results, "USER_DB", tmp_path / "b.sqlite")
    with pytest.raises(UserError, match="evaluate an agent first"):
        lb.default_db_paths()


def test_the_running_codes_versions_are_shown_when_present(db):
    results = lb.load_results([db], versions=(__version__, "0"))
    assert [s.name for s in results.submissions] == ["old-set"]


# -- the paper-style table ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper(results, tmp_path_factory):
    return lb.paper_table(results, entries_dir=tmp_path_factory.mktemp("no-entries"))


def test_paper_table_rows_are_the_entries_then_other_submissions(paper):
    labels = [r.label for r in paper.rows]
    n = len(ENTRIES)
    assert labels[:n] == [e.label for e in ENTRIES.values()]
    assert set(labels[n:]) == {"mine", "BR(16)", "partial", f"{FLOOR.name} (floor)"}


def test_paper_table_lists_cramped_room_first(paper):
    assert paper.layouts[0] == "cramped_room"


@pytest.mark.parametrize("layout", LAYOUTS)
def test_proxy_human_mean_and_se_equal_the_store(db, paper, layout):
    sid = _newest_id(db, "BR(8)")
    returns = [
        r
        for _, r, _, _ in episode_rows(
            db,
            "SELECT e.data FROM run_episodes e JOIN runs r ON e.run_id = r.id WHERE "
            "r.submission_id = ? AND r.partner_id = ?",
            sid,
            f"human-proxy/{layout}-v1",
        )
    ]
    got = next(r for r in paper.rows if r.label == "BR(8)").results[layout]
    assert (got.mean, got.se, got.episodes) == (
        pytest.approx(np.mean(returns)),
        pytest.approx(np.std(returns, ddof=1) / np.sqrt(len(returns))),
        2 * N,
    )


def test_entries_without_results_or_manifests_show_dashes(paper):
    view = fmt.paper_view(paper)
    row = next(r for r in view.rows if r[0].text == "BR(32)")
    assert [c.text for c in row[1:] if c.text != "105.0 ± 2.0"] == ["-"] * (len(row) - 2)


def test_paper_column_sits_beside_cramped_room_only(results, paper):
    headers = fmt.paper_view(paper).headers
    assert headers[1:3] == ("proxy human, cramped_room", "cramped_room, from the paper (Table 1)")
    ring = lb.paper_table(results, ["coordination_ring"])
    assert not any("paper" in h for h in fmt.paper_view(ring).headers)


def test_paper_column_holds_table_1_as_printed(paper):
    view = fmt.paper_view(paper)
    column = {r[0].text: r[2].text for r in view.rows[: len(ENTRIES)]}
    assert column == {e.label: lb.PAPER_TABLE_1.get(e.key, "-") for e in ENTRIES.values()}
    assert {k: v for k, v in column.items() if v != "-"} == {
        "SP": "91.2 ± 3.1",
        "BR(8)": "95.6 ± 2.2",
        "BR(16)": "100.8 ± 2.5",
        "BR(32)": "105.0 ± 2.0",
        "BR(H_speed)": "152",
    }


# -- training cost and learning curves from the manifests --------------------------------------


def _manifest(path: Path, steps: int, wall: float, **extra) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(
        json.dumps({"steps": steps, "extra": {"wall_time_s": wall, **extra}})
    )


@pytest.fixture
def entries_dir(tmp_path) -> Path:
    lay = tmp_path / "cramped_room"
    for seed in range(8):
        _manifest(lay / "population" / f"sp-s{seed}.pt", 1000, 10.0)
    _manifest(lay / "sp.pt", 1000, 10.0)
    partners = [f"sp-s{s}/cramped_room-v1" for s in range(8)]
    _manifest(lay / "br8.pt", 3000, 50.0, partners=partners)
    with open(lay / "sp.csv", "w") as f:
        f.write("update,env_steps,episode_return\n1,100,nan\n2,200,4.0\n3,300,20.0\n")
    return tmp_path


def test_best_response_cost_counts_its_self_play_partners(entries_dir):
    cost = lb.training_cost(entries_dir, "cramped_room", "br8")
    assert cost == lb.TrainingCost(sp_models=8, env_steps=3000 + 8 * 1000, wall_s=50.0 + 80.0)


def test_self_play_entry_costs_one_model(entries_dir):
    assert lb.training_cost(entries_dir, "cramped_room", "sp") == lb.TrainingCost(1, 1000, 10.0)


def test_missing_partner_manifest_leaves_steps_unknown(entries_dir):
    (entries_dir / "cramped_room" / "population" / "sp-s3.json").unlink()
    assert lb.training_cost(entries_dir, "cramped_room", "br8") == lb.TrainingCost(8, None, None)


def test_missing_entry_manifest_gives_no_cost(entries_dir):
    assert lb.training_cost(entries_dir, "counter_circuit", "sp") == lb.MISSING_COST


def test_cost_of_a_checkpoint_is_read_through_its_verified_manifest(tmp_path):
    from ahtbench import nets

    model = nets.ActorCritic(nets.PolicyConfig.for_layout("cramped_room"))
    path = tmp_path / "cramped_room" / "sp.pt"
    path.parent.mkdir()
    nets.save_policy(
        path,
        model,
        layout="cramped_room",
        seed=0,
        steps=777,
        trainer="ppo",
        extra={"wall_time_s": 12.5},
    )
    assert lb.training_cost(tmp_path, "cramped_room", "sp") == lb.TrainingCost(1, 777, 12.5)
    path.write_bytes(path.read_bytes() + b"x")  # sha256 no longer matches: not trusted
    assert lb.training_cost(tmp_path, "cramped_room", "sp") == lb.MISSING_COST


def test_paper_table_shows_the_cost(results, entries_dir):
    paper = lb.paper_table(results, ["cramped_room"], entries_dir)
    row = next(r for r in fmt.paper_view(paper).rows if r[0].text == "BR(8)")
    assert [c.text for c in row[-3:]] == ["8", "11,000", "2 min"]


def test_learning_curves_skip_rows_without_finished_episodes(entries_dir):
    (curve,) = lb.learning_curves(["cramped_room"], entries_dir)["cramped_room"]
    assert curve.label == "SP" and curve.env_steps.tolist() == [200.0, 300.0]


# -- comparing two submissions -----------------------------------------------------------------


@pytest.fixture(scope="module")
def comparison(results):
    return lb.compare(results, "BR(8)", "SP")


def test_comparison_difference_equals_the_store(db, comparison):
    a, b = _cell_means(db, _newest_id(db, "BR(8)")), _cell_means(db, _newest_id(db, "SP"))
    overall = comparison.rows[-1]
    assert overall.group == "all" and overall.returns.n == len(a) == 2 * 2 * len(PARTNERS)
    assert overall.returns.diff == pytest.approx(np.mean([a[c] - b[c] for c in a]))


def test_comparison_category_rows_pair_their_cells(db, comparison):
    a, b = _cell_means(db, _newest_id(db, "BR(8)")), _cell_means(db, _newest_id(db, "SP"))
    row = next(r for r in comparison.rows if r.group == "slowed")
    cells = [c for c in a if c[1].startswith("chef-slowed")]
    assert row.returns.diff == pytest.approx(np.mean([a[c] - b[c] for c in cells]))


def test_comparison_ci_contains_the_difference(comparison):
    for row in comparison.rows:
        lo, hi = row.returns.diff_ci
        assert lo <= row.returns.diff <= hi


def test_comparing_an_agent_with_itself_gives_zero(results):
    row = lb.compare(results, "SP", "SP").rows[-1]
    assert row.returns.diff == 0 and row.returns.diff_ci == (0.0, 0.0)


def test_comparison_with_an_unknown_name_is_a_user_error(results):
    with pytest.raises(UserError, match="no submission named 'nobody'"):
        lb.compare(results, "SP", "nobody")


# -- statistics added for the leaderboard ------------------------------------------------------


def test_ragged_bootstrap_repeats_the_rectangular_one_when_sizes_agree():
    x = np.random.default_rng(3).normal(size=(4, 2, 7))
    rect = stats.bootstrap_cell_means(x, reps=40, random_state=5)
    ragged = stats.bootstrap_ragged_means(list(x.reshape(8, 7)), reps=40, random_state=5)
    assert np.array_equal(rect.reshape(40, 8), ragged)


def test_ragged_bootstrap_resamples_cells_of_different_sizes():
    boot = stats.bootstrap_ragged_means([np.full(3, 1.0), np.full(9, 2.0)], reps=10)
    assert boot.shape == (10, 2) and (boot == [1.0, 2.0]).all()


def test_paired_difference_of_a_constant_shift_has_a_point_interval():
    a = np.random.default_rng(0).normal(size=30)
    d = stats.paired_difference(a + 5.0, a, reps=200)
    assert d.diff == pytest.approx(5.0) and d.diff_ci == pytest.approx((5.0, 5.0))


def test_paired_difference_leaves_out_pairs_with_a_nan():
    d = stats.paired_difference(np.array([1.0, np.nan, 3.0]), np.array([0.0, 1.0, 1.0]))
    assert (d.n, d.diff) == (2, 1.5)


# -- formats: schema and numbers ---------------------------------------------------------------


def _md_rows(text: str) -> list[list[str]]:
    return [
        [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        for line in text.splitlines()
        if line.startswith("|")
    ]


@pytest.mark.parametrize("which", ["ranking", "paper", "compare"])
def test_markdown_table_has_a_cell_per_header(board, paper, comparison, which):
    view = {
        "ranking": lambda: fmt.ranking_view(board),
        "paper": lambda: fmt.paper_view(paper),
        "compare": lambda: fmt.comparison_view(comparison),
    }[which]()
    rows = _md_rows(fmt.markdown_table(view))
    assert rows[0] == list(view.headers) and len(rows) == len(view.rows) + 2
    assert all(len(r) == len(view.headers) for r in rows)


def test_markdown_ranking_shows_the_rounded_scores(board):
    rows = _md_rows(fmt.markdown_table(fmt.ranking_view(board)))[2:]
    for md, r in zip(rows, board.rows, strict=True):
        shown = f"{r.overall.normalized + 0.0:.2f}".replace("-0.00", "0.00")  # zero has no sign
        assert md[1] == r.name and md[3].startswith(f"{shown} [")


def _read_csv(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


def test_ranking_csv_has_its_schema(board):
    text = fmt.ranking_csv(board)
    assert text.splitlines()[0].split(",") == list(fmt.RANKING_CSV_HEADER)


def test_ranking_csv_numbers_equal_the_store(db, board):
    rows = {(r["name"], r["group"]): r for r in _read_csv(fmt.ranking_csv(board))}
    sp = rows[("SP", "all")]
    expected = np.mean(list(_task_means(db, _newest_id(db, "SP")).values()))
    assert float(sp["mean_return"]) == pytest.approx(expected, abs=1e-6)
    assert float(sp["normalized"]) == pytest.approx(_sql_normalized(db, "SP"), abs=1e-6)
    assert (sp["rank"], rows[("partial", "all")]["rank"]) == ("3", "")


def test_ranking_csv_has_every_group_of_every_row(board):
    groups = {(r["name"], r["group"]) for r in _read_csv(fmt.ranking_csv(board))}
    per_row = 1 + len(board.categories) + len(board.layouts)
    assert len(groups) == per_row * (len(board.rows) - 1) + (1 + len(board.categories) + 1)


def test_crossplay_csv_numbers_equal_the_store(db, board):
    rows = _read_csv(fmt.crossplay_csv(board))
    assert list(rows[0]) == list(fmt.CROSSPLAY_CSV_HEADER)
    means = _task_means(db, _newest_id(db, "mine"))
    chef = _task_means(db, _newest_id(db, "reference:chef"))
    for r in (r for r in rows if r["name"] == "mine"):
        task = (r["layout"], r["partner_id"])
        assert float(r["mean_return"]) == pytest.approx(means[task], abs=1e-6)
        assert float(r["reference_return"]) == pytest.approx(chef[task], abs=1e-6)


def test_paper_csv_numbers_equal_the_paper_table(paper):
    rows = _read_csv(fmt.paper_csv(paper))
    # an entry with results: its seed-0 row and the mean row; everything else one row a layout
    with_seeds = sum(1 for row in paper.rows for lay in paper.layouts if row.seeds.get(lay))
    assert list(rows[0]) == list(fmt.PAPER_CSV_HEADER)
    assert len(rows) == len(paper.rows) * 2 + with_seeds
    sp = [r for r in rows if r["label"] == "SP" and r["layout"] == "cramped_room"]
    assert [r["training_seed"] for r in sp] == ["0", "mean"]
    assert float(sp[1]["mean"]) == pytest.approx(paper.rows[0].results["cramped_room"].mean)
    assert sp[1]["paper_table_1"] == "91.2 ± 3.1" and sp[1]["env_steps"] == ""


# -- an entry's three training seeds ----------------------------------------------------------

SEED_LEVELS = {0: 90, 1: 60, 2: 120}


@pytest.fixture(scope="module")
def seeded(tmp_path_factory) -> lb.Results:
    """SP stored with its training seeds 1 and 2 (proxy human only, as the refresh does)."""
    path = tmp_path_factory.mktemp("seeds") / "results.sqlite"
    with Store(path) as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, FLOOR.name, FLOOR.factory, 40, reference=True)
        _add(s, "SP", "/repo/agents/reference/sp.py", SEED_LEVELS[0])
        _add(s, "SP seed 1", "/repo/agents/reference/sp.py", SEED_LEVELS[1])  # --agent-seed 1
        # stored before an entry was one file: its seeds had files of their own
        _add(s, "SP seed 2", "/repo/agents/reference/sp-seed2.py", SEED_LEVELS[2])
        _add(s, "SP seed 3", "/repo/agents/reference/sp.py", 300)  # no such training seed
    return lb.load_results([path])


def test_other_training_seeds_are_not_ranked(seeded):
    roles = {s.name: (s.role, s.entry, s.training_seed) for s in seeded.submissions}
    assert roles["SP"] == (lb.REFERENCE, "sp", 0)
    assert roles["SP seed 1"] == roles["SP seed 2"][:2] + (1,) == (lb.SEED_ROLE, "sp", 1)
    assert roles["SP seed 3"][0] == lb.SUBMISSION
    names = {r.name for r in lb.leaderboard(seeded).rows}
    assert "SP" in names and not names & {"SP seed 1", "SP seed 2"}


def test_paper_table_gives_the_mean_over_seeds_and_the_se_across_them(seeded, tmp_path):
    table = lb.paper_table(seeded, ["cramped_room"], entries_dir=tmp_path)
    sp = table.rows[0]
    seed_means = [sp.seeds["cramped_room"][k].mean for k in (0, 1, 2)]
    got = sp.results["cramped_room"]
    assert got.training_seeds == (0, 1, 2)
    assert got.mean == pytest.approx(np.mean(seed_means))
    assert got.se == pytest.approx(np.std(seed_means, ddof=1) / np.sqrt(3))
    assert seed_means[1] < seed_means[0] < seed_means[2]  # each seed is its own submission
    assert fmt.paper_view(table).rows[0][1].text == f"{got.mean:.1f} ± {got.se:.1f}"
    rows = [r for r in _read_csv(fmt.paper_csv(table)) if r["label"] == "SP"]
    assert [r["training_seed"] for r in rows] == ["0", "1", "2", "mean"]
    assert [float(r["mean"]) for r in rows[:3]] == pytest.approx(seed_means)


def test_an_entry_with_seed_0_only_is_marked_so(paper):
    cell = next(r for r in fmt.paper_view(paper).rows if r[0].text == "SP")[1]
    assert cell.text.endswith(" (seed 0)")


def test_refresh_plan_evaluates_other_seeds_where_their_checkpoints_are(tmp_path):
    (tmp_path / "sp.py").write_text("")
    (tmp_path / "coordination_ring").mkdir()
    (tmp_path / "coordination_ring" / "sp-seed1.pt").write_text("")
    (tmp_path / "coordination_ring" / "br8-seed1.pt").write_text("")  # br8.py is missing
    plan = lb.refresh_plan(tmp_path)
    assert plan.seeds == (
        lb.RefreshRun("SP seed 1", tmp_path / "sp.py", ("coordination_ring",), lb.SEED_PARTNERS, 1),
    )
    assert [r.label for r in plan.runs(["cramped_room"])] == ["SP", lb.RANDOM_FLOOR_NAME]
    assert plan.runs(["coord_ring"])[-1].layouts == ("coordination_ring",)


def test_comparison_csv_numbers_equal_the_comparison(comparison):
    rows = _read_csv(fmt.comparison_csv(comparison))
    assert list(rows[0]) == list(fmt.COMPARISON_CSV_HEADER)
    assert float(rows[-1]["return_diff"]) == pytest.approx(comparison.rows[-1].returns.diff)


def test_latex_rows_have_a_cell_per_column(board, paper):
    text = fmt.leaderboard_latex(board, paper)
    for block in re.findall(r"\\begin\{tabular\}\{(\w+)\}(.*?)\\end\{tabular\}", text, re.S):
        spec, body = block
        lines = [x for x in body.splitlines() if x.endswith(r"\\")]
        assert lines and all(len(re.split(r"(?<!\\)&", x)) == len(spec) for x in lines)


def test_latex_escapes_special_characters():
    assert fmt.latex_escape("cramped_room 95% ± #1") == r"cramped\_room 95\% $\pm$ \#1"


class _Tables(HTMLParser):
    """Collects each table's header texts and body rows of (text, data-sort), and every link."""

    def __init__(self):
        super().__init__()
        self.tables, self.links, self.cell, self.part = {}, [], None, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.links += [v for k, v in attrs if k in ("src", "href")]
        if tag == "table":
            self.table = self.tables.setdefault(a["id"], {"headers": [], "rows": []})
        elif tag in ("thead", "tbody"):
            self.part = tag
        elif tag == "tr" and self.part == "tbody":
            self.table["rows"].append([])
        elif tag in ("th", "td"):
            self.cell = ["", a.get("data-sort")]

    def handle_data(self, data):
        if self.cell is not None:
            self.cell[0] += data

    def handle_endtag(self, tag):
        if tag in ("th", "td"):
            if self.part == "thead":
                self.table["headers"].append(self.cell[0])
            else:
                self.table["rows"][-1].append(tuple(self.cell))
            self.cell = None


@pytest.fixture(scope="module")
def page(board, paper) -> str:
    return fmt.leaderboard_html(board, paper, {})


def test_html_tables_have_a_cell_per_header(page, board):
    parser = _Tables()
    parser.feed(page)
    ranking = parser.tables["ranking"]
    rows = ranking["rows"]
    assert ranking["headers"] == list(fmt.ranking_view(board).headers)
    assert len(rows) == len(board.rows) and all(len(r) == len(ranking["headers"]) for r in rows)


def test_html_sort_keys_are_the_unrounded_scores(page, board):
    parser = _Tables()
    parser.feed(page)
    for cells, r in zip(parser.tables["ranking"]["rows"], board.rows, strict=True):
        assert float(cells[3][1]) == pytest.approx(r.overall.normalized, abs=1e-12)


def test_html_page_loads_nothing_from_the_network(page):
    parser = _Tables()
    parser.feed(page)
    assert parser.links == [] and "http" not in page and "<script src" not in page


def test_html_page_inlines_the_plots(page, board):
    assert page.count("<svg") == 1 + len(board.layouts)


# -- plots -------------------------------------------------------------------------------------


def test_plot_files_are_well_formed_svg(board, entries_dir):
    curves = lb.learning_curves(["cramped_room"], entries_dir)
    files = fmt.plot_files(board, curves)
    assert set(files) == {
        "categories.svg",
        "crossplay-cramped_room.svg",
        "crossplay-coordination_ring.svg",
        "curves-cramped_room.svg",
    }
    for text in files.values():
        assert ET.fromstring(text).tag == "{http://www.w3.org/2000/svg}svg"


def _bars(svg: str) -> list[ET.Element]:
    ns = "{http://www.w3.org/2000/svg}"
    return [e for e in ET.fromstring(svg).iter(f"{ns}rect") if e.get("class") == "bar"]


def test_bar_chart_draws_a_bar_per_finite_value():
    series = [
        plots.BarSeries("a", [0.5, np.nan], [0.4, np.nan], [0.6, np.nan]),
        plots.BarSeries("b", [1.0, 0.25], [0.9, 0.2], [1.0, 0.3]),
    ]
    assert len(_bars(plots.bar_chart("t", ["x", "y"], series, "score", y_max=1.0))) == 3


def test_bar_heights_are_proportional_to_values():
    series = [plots.BarSeries("a", [0.25, 1.0], [0.25, 1.0], [0.25, 1.0])]
    low, high = (float(b.get("height")) for b in _bars(plots.bar_chart("t", "xy", series, "s")))
    assert high == pytest.approx(4 * low, rel=0.01)


def test_category_chart_tooltips_carry_the_scores(board):
    titles = [
        b.find("{http://www.w3.org/2000/svg}title").text for b in _bars(fmt.category_chart(board))
    ]
    sp = _row(board, "SP").overall
    assert (
        f"SP, all: {sp.normalized:.3f} [{sp.normalized_ci[0]:.3f}, {sp.normalized_ci[1]:.3f}]"
        in titles
    )


def test_heatmap_greys_cells_without_a_value():
    svg = plots.heatmap(
        "t", ["r"], ["a", "b"], np.array([[0.5, np.nan]]), [["1", ""]], [["x", "y"]]
    )
    fills = [
        e.get("fill")
        for e in ET.fromstring(svg).iter("{http://www.w3.org/2000/svg}rect")
        if e.get("class") == "cell"
    ]
    assert fills[1] == plots.MISSING and fills[0] != plots.MISSING


def test_line_chart_breaks_the_line_at_nan():
    svg = plots.line_chart("t", [plots.LineSeries("a", [0, 1, 2, 3], [1, np.nan, 2, 3])], "x", "y")
    path = next(
        e
        for e in ET.fromstring(svg).iter("{http://www.w3.org/2000/svg}path")
        if e.get("class") == "line"
    )
    assert path.get("d").count("M") == 2


def test_nice_ticks_cover_the_range_in_round_steps():
    assert plots.nice_ticks(0, 0.93, 4) == [0.0, 0.5, 1.0]
    assert plots.nice_ticks(0, 340, 5) == [0, 100, 200, 300, 400]


# -- the command -------------------------------------------------------------------------------


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(["leaderboard", *argv])
    return code, out.getvalue(), err.getvalue()


def test_cli_prints_the_ranking_with_its_provenance(db):
    code, out, _ = _cli(["--db", str(db)])
    assert code == 0 and "score [95% CI]" in out and f"partner set {PSV}" in out
    assert out.index(" BR(8) ") < out.index(" SP ") < out.index(" partial ")


def test_cli_paper_markdown_is_the_paper_table(db):
    code, out, _ = _cli(["--db", str(db), "--paper", "--format", "md", "--layouts", "cramped_room"])
    rows = _md_rows(out)
    assert code == 0 and rows[0][:3] == [
        "entry",
        "proxy human, cramped_room",
        "cramped_room, from the paper (Table 1)",
    ]
    assert [r[0] for r in rows[2 : 2 + len(ENTRIES)]] == [e.label for e in ENTRIES.values()]


def test_an_ordering_compares_each_step_later_minus_earlier(results):
    chain = lb.compare_chain(results, ["SP", "BR(8)", "mine"])
    assert [(c.b, c.a) for c in chain] == [("SP", "BR(8)"), ("BR(8)", "mine")]
    step = lb.compare(results, "BR(8)", "SP").rows[-1].normalized
    assert chain[0].rows[-1].normalized.diff == pytest.approx(step.diff)
    view = fmt.chain_view(chain)
    assert [r[0].text for r in view.rows] == ["SP < BR(8)", "BR(8) < mine"]
    # the fixture's levels: BR(8) 120 above SP 90, mine 60 below BR(8)
    assert [r[-1].text for r in view.rows] == ["holds", "reversed"]


def test_an_ordering_of_entries_shows_their_proxy_human_seed_means(results, tmp_path):
    chain = lb.compare_chain(results, ["SP", "BR(8)", "mine"], ["cramped_room"])
    paper = lb.paper_table(results, ["cramped_room"], entries_dir=tmp_path)
    view = fmt.chain_view(chain, paper)
    sp, br8 = (paper.rows[i].results["cramped_room"] for i in (0, 1))
    want = f"{br8.mean - sp.mean:.1f} ± {np.hypot(br8.se, sp.se):.1f} (1 seed)"
    assert [r[-1].text for r in view.rows] == [want, "-"]  # "mine" is no reference entry
    assert "proxy human, mean over training seeds" in view.headers[-1]


def test_a_verdict_needs_a_ci_clear_of_zero():
    def diff(lo, hi):
        return stats.PairedDifference(1, 0.0, 0.0, (lo + hi) / 2, (lo, hi))

    assert fmt.chain_verdict(diff(0.01, 0.2)) == "holds"
    assert fmt.chain_verdict(diff(-0.2, -0.01)) == "reversed"
    assert fmt.chain_verdict(diff(-0.1, 0.1)) == "not resolved"


def test_cli_compare_of_an_ordering_and_of_one_name(db):
    code, out, _ = _cli(["--db", str(db), "--compare", "SP", "BR(8)", "mine", "--format", "csv"])
    rows = _read_csv(out)
    assert code == 0 and list(rows[0]) == list(fmt.CHAIN_CSV_HEADER) and len(rows) == 2
    code, out, err = _cli(["--db", str(db), "--compare", "SP"])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "two names" in err


def test_cli_compare_prints_each_category(db):
    code, out, _ = _cli(["--db", str(db), "--compare", "BR(8)", "SP", "--format", "csv"])
    assert code == 0 and [r["group"] for r in _read_csv(out)] == [
        "human-proxy",
        "slowed",
        "biased",
        "all",
    ]


def test_cli_out_writes_every_format(db, tmp_path):
    out = tmp_path / "out"
    code, _, err = _cli(
        [
            "--db",
            str(db),
            "--format",
            "md",
            "csv",
            "latex",
            "html",
            "--out",
            str(out),
            "--entries",
            str(tmp_path / "no-entries"),  # no learning curves: the set of files is fixed
        ]
    )
    names = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()}
    assert code == 0 and names == {
        "leaderboard.md",
        "leaderboard.csv",
        "crossplay.csv",
        "paper.csv",
        "leaderboard.tex",
        "index.html",
        "plots/categories.svg",
        "plots/crossplay-cramped_room.svg",
        "plots/crossplay-coordination_ring.svg",
    }, err


def test_generated_files_do_not_depend_on_the_run(db, tmp_path):
    for name in ("a", "b"):
        _cli(["--db", str(db), "--format", "md", "csv", "html", "--out", str(tmp_path / name)])
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.*"))
    assert all(
        (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes() for f in files
    )


def _one_error_line(code, err) -> str:
    err = err.strip()
    assert code == 2 and err.startswith("error: ") and "\n" not in err, err
    return err


def test_cli_missing_results_file_exits_2_with_one_line(tmp_path):
    err = _one_error_line(*_cli(["--db", str(tmp_path / "none.sqlite")])[::2])
    assert "does not exist" in err and not (tmp_path / "none.sqlite").exists()


def test_cli_corrupt_results_file_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.sqlite"
    bad.write_bytes(b"this is not a database" * 100)
    err = _one_error_line(*_cli(["--db", str(bad)])[::2])
    assert str(bad) in err and ("damaged" in err or "not an SQLite database" in err)


def test_cli_empty_results_file_says_to_evaluate_first(tmp_path):
    with Store(tmp_path / "empty.sqlite"):
        pass
    err = _one_error_line(*_cli(["--db", str(tmp_path / "empty.sqlite")])[::2])
    assert "no finished runs yet" in err and "ahtbench evaluate" in err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--layouts", "nowhere"], "unknown layout 'nowhere'"),
        (["--categories", "telepathic"], "unknown partner category 'telepathic'"),
        (["--compare", "SP", "nobody"], "no submission named 'nobody'"),
    ],
)
def test_cli_bad_selection_exits_2_with_one_line(db, argv, message):
    assert message in _one_error_line(*_cli(["--db", str(db), *argv])[::2])


def test_cli_refresh_without_entry_files_exits_2(tmp_path):
    code, _, err = _cli(
        ["--refresh", "--entries", str(tmp_path), "--db", str(tmp_path / "r.sqlite")]
    )
    assert "skipping SP" in err and "no reference entry files" in _one_error_line(
        code, err.splitlines()[-1]
    )


@pytest.fixture(scope="module")
def refreshed(tmp_path_factory):
    """`--refresh` with two entry files (copies of the random example) on the fake partners."""
    root = tmp_path_factory.mktemp("refresh")
    entries = root / "reference"
    entries.mkdir()
    for key in ("sp", "br8"):
        shutil.copy(REPO / "agents" / "examples" / "random_agent.py", entries / f"{key}.py")
    db, out = root / "r.sqlite", root / "out"
    argv = ["--refresh", "--entries", str(entries), "--db", str(db), "--out", str(out)]
    argv += ["--layouts", "cramped_room", "--episodes", "2", "--registry", FAKE]
    return (*_cli(argv), db, out)


def test_refresh_plan_finds_the_entry_files(tmp_path):
    (tmp_path / "br16.py").write_text("")
    plan = lb.refresh_plan(tmp_path)
    assert [label for label, _ in plan.found] == ["BR(16)"]
    assert len(plan.missing) == len(ENTRIES) - 1
    assert plan.floors == ((lb.RANDOM_FLOOR_NAME, lb.RANDOM_AGENT),)


def test_refresh_stores_the_entries_under_their_labels(refreshed):
    code, _, err, db, _ = refreshed
    board = lb.leaderboard(lb.load_results([db]))
    roles = {r.name: r.submission.role for r in board.rows}
    assert code == 0 and roles == {
        "SP": lb.REFERENCE,
        "BR(8)": lb.REFERENCE,
        "random": lb.FLOOR_ROLE,
        FLOOR.name: lb.FLOOR_ROLE,
    }, err


def test_refresh_evaluates_other_training_seeds_with_their_partners_only(tmp_path, monkeypatch):
    import importlib

    refresh = importlib.import_module("ahtbench.leaderboard.refresh")
    monkeypatch.setattr(refresh, "SEED_PARTNERS", "circling/*")  # the fake registry has no BC
    entries = tmp_path / "reference"
    (entries / "cramped_room").mkdir(parents=True)
    (entries / "sp.py").write_text(
        "from ahtbench.agent import RandomAgent\n"
        "def make_agent(layout, seed=0):\n"
        "    return RandomAgent(layout)\n"
    )
    (entries / "cramped_room" / "sp-seed1.pt").write_text("")  # only its presence counts here
    db = tmp_path / "r.sqlite"
    argv = ["--refresh", "--entries", str(entries), "--db", str(db), "--out", str(tmp_path / "o")]
    code, _, err = _cli([*argv, "--layouts", "cramped_room", "--episodes", "2", "--registry", FAKE])
    results = lb.load_results([db])
    seed = results.get("SP seed 1")
    assert code == 0 and seed.role == lb.SEED_ROLE and seed.training_seed == 1, err
    assert seed.fingerprint != results.get("SP").fingerprint  # one file, two submissions
    assert {pid for _, pid in seed.categories} == {"circling/cramped_room-v1"}
    assert "SP seed 1" not in {r.name for r in lb.leaderboard(results).rows}


def test_refresh_says_which_entries_it_skipped(refreshed):
    _, _, err, _, _ = refreshed
    assert "skipping BR(16)" in err and "skipping SP" not in err


def test_refresh_writes_the_markdown_csv_and_html(refreshed):
    _, _, _, db, out = refreshed
    assert {p.name for p in out.iterdir()} == {
        "leaderboard.md",
        "leaderboard.csv",
        "crossplay.csv",
        "paper.csv",
        "index.html",
        "plots",
    }
    assert "| BR(8) | reference |" in (out / "leaderboard.md").read_text()


def test_refresh_leaves_one_compact_results_file(refreshed):
    _, _, _, db, _ = refreshed
    assert sorted(p.name for p in db.parent.glob("r.sqlite*")) == ["r.sqlite"]


# -- the bundled leaderboard -------------------------------------------------------------------

BUNDLED = REPO / "leaderboard"


def test_the_bundled_results_file_is_committed():
    assert (BUNDLED / "results.sqlite").is_file(), "make it with: ahtbench leaderboard --refresh"


def test_bundled_leaderboard_is_in_sync_with_its_results(tmp_path):
    code, _, err = _cli(
        [
            "--db",
            str(BUNDLED / "results.sqlite"),
            "--format",
            "md",
            "csv",
            "html",
            "--out",
            str(tmp_path),
        ]
    )
    made = {p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file()}
    have = {
        p.relative_to(BUNDLED)
        for p in BUNDLED.rglob("*")
        if p.is_file() and p.suffix in (".md", ".csv", ".html", ".svg")
    }
    assert code == 0 and made == have, err
    stale = [str(f) for f in made if (tmp_path / f).read_bytes() != (BUNDLED / f).read_bytes()]
    assert not stale, (
        "regenerate with: ahtbench leaderboard --db leaderboard/results.sqlite --format md csv "
        f"html --out leaderboard ({stale})"
    )


@pytest.fixture(scope="module")
def bundled_board() -> lb.Leaderboard:
    return lb.leaderboard(lb.load_results([BUNDLED / "results.sqlite"]))


def test_bundled_leaderboard_shows_every_entry_ranked_on_all_five_layouts(bundled_board):
    refs = [r for r in bundled_board.rows if r.submission.role == lb.REFERENCE]
    assert {r.submission.entry for r in refs} == set(ENTRIES)
    assert all(r.rank is not None and set(r.layouts) == set(lb.LAYOUTS) for r in refs)


OTHER_LAYOUTS = "asymmetric_advantages,coordination_ring,forced_coordination,counter_circuit"
PAPER_ORDERING = ["SP", "BR(8)", "BR(16)", "BR(32)", "BR(H_speed)"]
# marker -> the arguments of `ahtbench leaderboard --db <bundled> ... --format md`; the blocks live
# on the docs pages of their topic (tests/doc_pages.py finds them)
GENERATED_BLOCKS = {
    "paper-table": ["--paper", "--layouts", "cramped_room"],
    "paper-table-others": ["--paper", "--layouts", OTHER_LAYOUTS],
    "ordering-table": ["--compare", *PAPER_ORDERING, "--layouts", "cramped_room"],
    "ordering-table-asymmetric": [
        "--compare",
        *PAPER_ORDERING,
        "--layouts",
        "asymmetric_advantages",
    ],
    "ordering-table-coordination": ["--compare", *PAPER_ORDERING, "--layouts", "coordination_ring"],
    "ordering-table-forced": ["--compare", *PAPER_ORDERING, "--layouts", "forced_coordination"],
    "ordering-table-counter": ["--compare", *PAPER_ORDERING, "--layouts", "counter_circuit"],
}


@pytest.mark.parametrize("marker", GENERATED_BLOCKS)
def test_documented_tables_are_the_commands_output(marker):
    argv = ["--db", str(BUNDLED / "results.sqlite"), *GENERATED_BLOCKS[marker], "--format", "md"]
    code, out, _ = _cli(argv)
    found = doc_pages.blocks(marker)
    shown = " ".join(f"'{a}'" if "(" in a else a for a in argv)
    assert code == 0 and found, f"no page of README.md or docs/ has the {marker} markers"
    for page, block in found.items():
        assert block.strip() == out.strip(), (
            f"paste the output of `ahtbench leaderboard {shown}` between the {marker} markers in "
            f"{doc_pages.name(page)}"
        )


def test_headline_ranking_is_the_bundled_leaderboards(bundled_board):
    view = fmt.ranking_view(bundled_board)
    table = fmt.markdown_table(view).split("\n", 2)[2]  # without the heading
    expected = table.strip().rsplit("\n\n", 1)[0]  # without the provenance line
    found = doc_pages.blocks("ranking-table")
    assert doc_pages.REPO / "README.md" in found, "the README lost its ranking-table markers"
    for page, block in found.items():
        assert block.strip() == expected, (
            "paste the '## Ranking' section of leaderboard/leaderboard.md (without its heading and "
            f"provenance line) between the ranking-table markers in {doc_pages.name(page)}"
        )


def test_zero_is_shown_without_a_sign():
    from ahtbench.leaderboard.views import _f

    assert _f(-1e-13, 2) == "0.00" and _f(-0.004, 2) == "0.00" and _f(-0.005001, 2) == "-0.01"


@pytest.mark.parametrize("layout", lb.LAYOUTS)
def test_bundled_always_stay_agent_scores_zero_on_every_layout(bundled_board, layout):
    floor = _row(bundled_board, FLOOR.name)
    assert floor.layouts[layout].normalized == pytest.approx(0.0, abs=0.02)


def test_an_entry_not_above_the_floor_rows_is_named(tmp_path):
    path = tmp_path / "r.sqlite"
    with Store(path) as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, FLOOR.name, FLOOR.factory, 40, reference=True)
        _add(s, "random", "/x/random_agent.py", 60, sha=sha256_file(lb.RANDOM_AGENT))
        _add(s, "SP", "/repo/agents/reference/sp.py", 30)  # below both floor rows
        _add(s, "BR(8)", "/repo/agents/reference/br8.py", 150)
    board = lb.leaderboard(lb.load_results([path]))
    assert set(board.below_floor()) == {("SP", lay) for lay in LAYOUTS}
    assert "Not above every floor row" in fmt.below_floor_text(board)
    assert "SP" in fmt.below_floor_text(board) and "BR(8)" not in fmt.below_floor_text(board)


def test_refresh_evaluates_an_entry_trained_on_some_layouts_there_only(tmp_path):
    from ahtbench.leaderboard.refresh import refresh_plan

    (tmp_path / "cramped_room").mkdir()
    shutil.copy(REPO / "agents" / "reference" / "ppo-bc.py", tmp_path / "ppo-bc.py")
    shutil.copy(REPO / "agents" / "reference" / "sp.py", tmp_path / "sp.py")
    (tmp_path / "cramped_room" / "ppo-bc.pt").write_text("")  # only its presence counts here
    runs = {r.label: r.layouts for r in refresh_plan(tmp_path).runs()}
    assert runs["PPO_BC"] == ("cramped_room",)
    assert runs["SP"] is None  # no checkpoint of it here at all: every layout, as its file says
    assert refresh_plan(tmp_path).runs(["counter_circuit"])[0].label == "SP"
