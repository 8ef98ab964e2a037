"""`ahtbench data export-human`: people's stored games as JSON lines and in Carroll et al.'s
trials format, which ahtbench's own human data converter reads and `train-partners bc` trains on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ahtbench.cli import main
from ahtbench.humans import data as humandata
from ahtbench.humans import export
from ahtbench.humans.replay import replay
from ahtbench.overcooked.engine import HORIZON
from ahtbench.overcooked.layouts import get_layout
from ahtbench.web.game import Game
from ahtbench.web.players import resolve_agent
from ahtbench.web.records import Drops, GameStart, GameStore

STEPS = 60


def _store_games(db, statuses, steps=STEPS, layout="cramped_room"):
    """Games of random play stored as serve stores them; returns their human seats."""
    spec = resolve_agent("random", "test")
    store = GameStore(db)
    seats = []
    try:
        sub_id = store.call(store.submission_id, spec.record).result()
        for i, status in enumerate(statuses):
            rng = np.random.default_rng(i)
            game = Game(get_layout(layout), seed=i, human_seat=i % 2, steps=steps)
            while not game.done:
                game.step(int(rng.integers(6)), int(rng.integers(6)), False, 120.0)
                game.note_latency(1.0)
            start = GameStart(
                "pilot", f"{i:032x}", sub_id, "random", spec.sha256, i, i, steps, 0.15
            )
            gid, *_ = store.call(
                store.begin_game,
                "pilot",
                start.participant,
                lambda s, planned=(start, game): planned,
            ).result()
            reason = None if status == "complete" else "the client left"
            store.call(
                store.finish_game, gid, start, game, status, reason, Drops(), 0, "t", 1.0
            ).result()
            seats.append(game.human_seat)
    finally:
        store.close()
    return seats


@pytest.fixture
def exported(tmp_path, monkeypatch):
    db = tmp_path / "results.sqlite"
    seats = _store_games(db, ["complete"] * 4 + ["incomplete"])
    n, npz = export.export_carroll(db, tmp_path / "data", "train", include_short=True)
    monkeypatch.setenv(humandata.DATA_ENV, str(tmp_path / "data"))
    return n, npz, seats


def test_carroll_export_writes_the_complete_games_only(exported):
    n, npz, _ = exported
    assert n == 4 and npz.is_file() and npz.with_name("clean_train_trials.pickle").is_file()


def test_carroll_export_replays_exactly_through_the_human_data_converter(exported):
    games = humandata.load("cramped_room", "train")
    result = replay(games)
    assert games.n_trials == 4 and result.n_transitions == 4 * STEPS
    assert result.n_exact == result.n_transitions


def test_carroll_export_marks_which_seat_the_person_played(exported):
    _, _, seats = exported
    games = humandata.load("cramped_room", "train")
    for k, seat in enumerate(seats[:4]):
        rows = games.trial_rows(k)
        assert games.is_human[rows, seat].all() and not games.is_human[rows, 1 - seat].any()


def test_train_partners_bc_trains_on_an_export_from_the_people_only(exported, tmp_path):
    from ahtbench.train import bc

    config = bc.BCConfig(seeds=(0,), max_epochs=2, selection_episodes=2, val_block=20)
    manifest = bc.train_partner("cramped_room", "train", config=config, out_dir=tmp_path / "bc")
    games = humandata.load("cramped_room", "train")
    x, _, _ = bc.dataset(games, drop_joint_waits=True)
    assert manifest["human_data"]["transitions"] == 4 * STEPS
    assert sum(manifest["samples"].values()) == len(x) < 4 * STEPS  # one seat per transition
    assert (tmp_path / "bc" / "bc-train" / "cramped_room-v1.pt").is_file()


def test_jsonl_export_has_every_step_and_state(tmp_path):
    db = tmp_path / "results.sqlite"
    _store_games(db, ["complete", "complete"])
    out = tmp_path / "games.jsonl"
    assert export.export_jsonl(db, out, include_short=True) == 2
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    for game in lines:
        assert len(game["actions"]) == len(game["human_ms"]) == STEPS
        assert len(game["states"]) == STEPS + 1
        assert game["agent_sha256"] and game["participant"]


def test_export_leaves_out_short_games_unless_asked(tmp_path, capsys):
    db = tmp_path / "results.sqlite"
    _store_games(db, ["complete"])
    assert export.export_jsonl(db, tmp_path / "a.jsonl") == 0
    code = main(
        [
            "data",
            "export-human",
            "--format",
            "carroll",
            "--db",
            str(db),
            "--out",
            str(tmp_path / "d"),
        ]
    )
    assert code == 2 and "--include-short" in capsys.readouterr().err


def test_export_of_a_full_length_game(tmp_path):
    db = tmp_path / "results.sqlite"
    _store_games(db, ["complete"], steps=HORIZON)
    assert export.export_jsonl(db, tmp_path / "a.jsonl") == 1


def test_export_from_a_missing_results_file_is_one_line(tmp_path, capsys):
    assert main(["data", "export-human", "--db", str(tmp_path / "none"), "--out", "x.jsonl"]) == 2
    assert "does not exist" in capsys.readouterr().err
