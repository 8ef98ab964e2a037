"""Human data: fetch errors, the restricted unpickler, state/action conversion, replay agreement."""

from __future__ import annotations

import hashlib
import io
import pickle
import subprocess
import tarfile
from collections import OrderedDict

import numpy as np
import pytest

from ahtbench.humans import data as humandata
from ahtbench.humans.replay import replay
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import POT_EMPTY, Action, CellCode, Direction, Item
from ahtbench.overcooked.layouts import LAYOUTS

LAYOUT_NAMES = tuple(humandata.LAYOUT_NAMES.values())
needs_data = pytest.mark.skipif(
    not humandata.available(), reason="human data not fetched: run `ahtbench data fetch`"
)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(humandata.DATA_ENV, str(tmp_path))
    return tmp_path


# -- cache and fetch errors ----------------------------------------------------------------------


def test_cache_dir_follows_ahtbench_data(cache):
    assert humandata.data_dir() == cache / "human_data"


def test_load_without_data_says_to_run_fetch(cache):
    with pytest.raises(humandata.HumanDataError, match="ahtbench data fetch"):
        humandata.load("cramped_room", "train")


def test_failed_download_says_which_files_to_place_where(cache, monkeypatch):
    def fail(*args, **kwargs):
        return subprocess.CompletedProcess(args, 1, "", "ERROR: No matching distribution found")

    monkeypatch.setattr(humandata.subprocess, "run", fail)
    with pytest.raises(humandata.HumanDataError, match=str(humandata.data_dir())):
        humandata.fetch(log=lambda line: None)


def test_fetch_refuses_a_cached_pickle_with_the_wrong_sha256(cache):
    humandata.data_dir().mkdir(parents=True)
    humandata.raw_path("train").write_bytes(b"not the human data")
    with pytest.raises(humandata.HumanDataError, match="sha256"):
        humandata.fetch(log=lambda line: None)


def _fake_sdist(path, payload: bytes) -> None:
    with tarfile.open(path, "w:gz") as tar:
        for split in humandata.SPLITS:
            info = tarfile.TarInfo(humandata._MEMBER.format(split=split))
            info.size = len(payload)
            tar.addfile(info, io.BytesIO(payload))


def test_fetch_refuses_an_sdist_whose_pickles_have_the_wrong_sha256(cache):
    (cache / "downloads").mkdir()
    _fake_sdist(cache / "downloads" / humandata.SDIST, b"tampered")
    with pytest.raises(humandata.HumanDataError, match="not the recorded"):
        humandata.fetch(log=lambda line: None)


def test_fetch_extracts_verified_pickles_from_a_cached_sdist(cache, monkeypatch):
    payload = b"stand-in pickle"
    digest = hashlib.sha256(payload).hexdigest()
    monkeypatch.setattr(humandata, "PICKLE_SHA256", {s: digest for s in humandata.SPLITS})
    monkeypatch.setattr(humandata, "convert_split", lambda split: humandata.converted_path(split))
    (cache / "downloads").mkdir()
    _fake_sdist(cache / "downloads" / humandata.SDIST, payload)
    humandata.fetch(log=lambda line: None)
    assert humandata.raw_path("test").read_bytes() == payload


# -- reading the pickles -------------------------------------------------------------------------


def test_unpickler_refuses_classes_a_dataframe_does_not_need():
    with pytest.raises(pickle.UnpicklingError, match="refusing"):
        humandata._DataFrameUnpickler(io.BytesIO(pickle.dumps(OrderedDict(a=1)))).load()


def test_unpickler_maps_pandas_1_int64index_onto_index():
    import pandas as pd

    found = humandata._DataFrameUnpickler(io.BytesIO()).find_class(
        "pandas.core.indexes.numeric", "Int64Index"
    )
    assert found is pd.Index


# -- conversion ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("json_action", "expected"),
    [
        ([0, -1], Action.UP),
        ([0, 1], Action.DOWN),
        ([1, 0], Action.RIGHT),
        ([-1, 0], Action.LEFT),
        ([0, 0], Action.STAY),
        ("INTERACT", Action.INTERACT),
    ],
)
def test_action_id_follows_jaxmarl_order(json_action, expected):
    assert humandata.action_id(json_action) == expected


@pytest.mark.parametrize(("onions", "status"), [(1, POT_EMPTY - 1), (2, POT_EMPTY - 2)])
def test_pot_status_of_a_filling_pot_counts_onions_down_from_23(onions, status):
    assert humandata.pot_status(onions, 0) == status


def test_pot_status_of_a_cooking_soup_is_20_minus_cook_time():
    assert humandata.pot_status(3, 7) == 13


def test_pot_status_clips_cook_time_past_20_to_ready():
    assert humandata.pot_status(3, 35) == engine.POT_READY


def _state(**players_extra):
    return {
        "players": [
            {"position": [1, 2], "orientation": [0, -1], **players_extra},
            {"position": [3, 1], "orientation": [-1, 0]},
        ],
        "objects": {
            "2,0": {"name": "soup", "position": [2, 0], "state": ["onion", 3, 5]},
            "0,2": {"name": "dish", "position": [0, 2]},
        },
        "order_list": ["onion"],
        "pot_explosion": False,
    }


def test_convert_state_uses_flat_cells_y_times_width_plus_x():
    pos, _, _, _ = humandata.convert_state(_state(), LAYOUTS["cramped_room"])
    assert pos.tolist() == [2 * 5 + 1, 1 * 5 + 3]


def test_convert_state_maps_orientation_vectors_to_directions():
    _, facing, _, _ = humandata.convert_state(_state(), LAYOUTS["cramped_room"])
    assert facing.tolist() == [Direction.UP, Direction.LEFT]


def test_convert_state_maps_a_held_dish_to_a_plate():
    held_dish = {"held_object": {"name": "dish", "position": [1, 2]}}
    _, _, held, _ = humandata.convert_state(_state(**held_dish), LAYOUTS["cramped_room"])
    assert held.tolist() == [Item.PLATE, Item.NOTHING]


def test_convert_state_puts_counter_items_and_pot_soups_in_cells():
    _, _, _, cells = humandata.convert_state(_state(), LAYOUTS["cramped_room"])
    assert (cells[2], cells[10]) == (CellCode.POT + 15, CellCode.COUNTER_PLATE)


def test_convert_state_refuses_an_object_on_the_floor():
    bad = _state()
    bad["objects"]["2,1"] = {"name": "onion", "position": [2, 1]}
    with pytest.raises(ValueError, match="FLOOR"):
        humandata.convert_state(bad, LAYOUTS["cramped_room"])


def test_compare_grids_ignores_start_cells():
    rows = ["XXPXX", "O  2O", "X1  X", "XDXSX"]
    assert humandata.compare_grids("cramped_room", rows) == []


def test_compare_grids_reports_a_different_tile():
    rows = ["XXPXX", "O  2O", "X1  X", "ODXSX"]
    assert humandata.compare_grids("cramped_room", rows) == [(0, 3, "O", "X")]


# -- the real data -------------------------------------------------------------------------------


@pytest.mark.data
@needs_data
@pytest.mark.parametrize("layout", LAYOUT_NAMES)
@pytest.mark.parametrize("split", humandata.SPLITS)
def test_replay_reproduces_at_least_98_percent_of_transitions(layout, split):
    result = replay(humandata.load(layout, split))
    assert result.agreement >= 0.98


@pytest.mark.data
@needs_data
@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_data_grid_has_the_tiles_of_our_classic_layout(layout):
    assert humandata.compare_grids(layout, list(humandata.load(layout, "train").grid)) == []


@pytest.mark.data
@needs_data
@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_trials_start_on_the_data_grids_start_cells(layout):
    games = humandata.load(layout, "train")
    (x0, y0), (x1, y1) = humandata.start_cells(games.grid)
    w = games.layout.width
    first = games.states.pos[games.step == 0]
    assert (first == [y0 * w + x0, y1 * w + x1]).all()


@pytest.mark.data
@needs_data
@pytest.mark.parametrize("split", humandata.SPLITS)
def test_converted_split_has_the_recorded_content_sha256(split):
    assert humandata.content_sha256(split) == humandata.CONVERTED_SHA256[split]


@pytest.mark.data
@needs_data
def test_replay_with_shuffled_actions_disagrees():
    games = humandata.load("cramped_room", "train")
    rng = np.random.default_rng(0)
    shuffled = humandata.HumanGames(**{**games.__dict__, "actions": rng.permutation(games.actions)})
    assert replay(shuffled).agreement < 0.9


@pytest.mark.data
@needs_data
def test_data_check_writes_one_json_row_per_layout_and_split(tmp_path):
    import argparse
    import json

    from ahtbench.commands import data

    parser = argparse.ArgumentParser()
    data.register(parser.add_subparsers())
    args = parser.parse_args(["data", "check", "--json", str(tmp_path / "check.json")])
    args.run(args)
    rows = json.loads((tmp_path / "check.json").read_text())
    assert sorted((r["split"], r["layout"]) for r in rows) == sorted(
        (s, n) for s in humandata.SPLITS for n in LAYOUT_NAMES
    )
