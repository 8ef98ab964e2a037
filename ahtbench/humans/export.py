"""People's stored games written out as human data: JSON lines, or Carroll et al.'s trials format.

* ``jsonl``: one JSON object per game: who played what (study, participant id, agent name and
  sha256, layout, seats, seeds, tick), then per step both actions, the person's time to the
  key, whether the agent missed the tick, the reward, and every state (after reset and after
  each step) as engine arrays (pos, facing, held, cells).
* ``carroll``: a folder laid out like ahtbench's human data cache: ``human_data/clean_<split>_
  trials.pickle``, a DataFrame with the columns of Carroll et al.'s ``clean_*_trials`` (state
  and joint action per step, in overcooked_ai's dict and action notation, plus
  ``player_<i>_is_human``), and the project-format ``human-<split>-v1.npz`` that ahtbench's own
  converter makes from it. So ``AHTBENCH_DATA=FOLDER ahtbench train-partners bc --splits
  <split> --out DIR`` trains BC partners on the people's actions (the agents' are left out).

Only complete games are written: incomplete and failed ones never are, and games shorter than
400 steps (tests, practice) only with ``include_short``.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from pathlib import Path

import numpy as np

from ahtbench.errors import UserError
from ahtbench.hashing import sha256_file
from ahtbench.humans import data as humandata
from ahtbench.overcooked.engine import (
    DIRECTION_XY,
    HORIZON,
    POT_EMPTY,
    POT_FULL,
    Action,
    CellCode,
    Item,
    State,
)
from ahtbench.overcooked.layouts import Layout, get_layout
from ahtbench.web.game import decode_state
from ahtbench.web.records import game_rows, step_rows

FORMATS = ("jsonl", "carroll")
_ITEM_NAME = {Item.ONION: "onion", Item.PLATE: "dish", Item.SOUP: "soup"}
_DATA_NAME = {ours: theirs for theirs, ours in humandata.LAYOUT_NAMES.items()}
_COOKED = ["onion", 3, humandata.SOUP_COOK_TIME]


def exported_games(db: sqlite3.Connection, study: str | None, include_short: bool) -> list[dict]:
    """Complete games (of one study, or all), with their steps and states, oldest first."""
    if not db.execute(
        "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'human_games'"
    ).fetchone():
        return []
    where, params = "status = 'complete'", ()
    if study is not None:
        where, params = where + " AND study = ?", (study,)
    if not include_short:
        where, params = where + " AND steps = ?", (*params, HORIZON)
    games = game_rows(db, where, params)
    for game in games:
        layout = get_layout(game["layout"])
        steps = step_rows(db, game["id"])
        game["states"] = [decode_state(game["initial_state"], layout, 0)] + [
            decode_state(s[-1], layout, s[0] + 1) for s in steps
        ]
        game["step_rows"] = steps
    return games


def _open(db_path: str | Path) -> sqlite3.Connection:
    path = Path(db_path)
    if not path.is_file():
        raise UserError(f"results file {path} does not exist; pass the --db that serve used")
    return sqlite3.connect(f"file:{path}?mode=ro", uri=True)


def _state_arrays(state: State) -> dict:
    return {
        "pos": state.pos[0].tolist(),
        "facing": state.facing[0].tolist(),
        "held": state.held[0].tolist(),
        "cells": state.cells[0].tolist(),
    }


def export_jsonl(db_path: str | Path, out: str | Path, study=None, include_short=False) -> int:
    """Write one JSON line per complete game to `out`; returns the number of games."""
    with contextlib.closing(_open(db_path)) as db:
        games = exported_games(db, study, include_short)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w") as f:
        for g in games:
            steps = g["step_rows"]
            record = {
                key: g[key]
                for key in (
                    "id", "study", "participant", "participant_index", "game_index",
                    "agent_name", "agent_sha256", "layout", "human_seat", "seed", "agent_seed",
                    "steps", "tick_s", "return", "started", "finished",
                )
            }  # fmt: skip
            record |= {
                "actions": [[s[1], s[2]] for s in steps],
                "human_ms": [s[5] for s in steps],
                "agent_missed": [bool(s[3]) for s in steps],
                "agent_lag": [s[4] for s in steps],
                "rewards": [s[7] for s in steps],
                "states": [_state_arrays(s) for s in g["states"]],
            }
            f.write(json.dumps(record, separators=(",", ":")) + "\n")
    return len(games)


def overcooked_ai_state(state: State, layout: Layout) -> dict:
    """One engine state as overcooked_ai's state dict (what `humandata.convert_state` reads)."""
    w = layout.width

    def xy(cell: int) -> list[int]:
        return [int(cell % w), int(cell // w)]

    def item(code: int, cell: int) -> dict:
        obj = {"name": _ITEM_NAME[Item(code)], "position": xy(cell)}
        if code == Item.SOUP:
            obj["state"] = list(_COOKED)
        return obj

    players = []
    for p in (0, 1):
        cell = int(state.pos[0, p])
        player = {
            "position": xy(cell),
            "orientation": DIRECTION_XY[int(state.facing[0, p])].tolist(),
        }
        if state.held[0, p]:
            player["held_object"] = item(int(state.held[0, p]), cell)
        players.append(player)
    objects = {}
    for cell, code in enumerate(state.cells[0].tolist()):
        if CellCode.COUNTER < code <= CellCode.COUNTER_SOUP:
            objects[str(tuple(xy(cell)))] = item(code - CellCode.COUNTER, cell)
        elif code >= CellCode.POT and code - CellCode.POT != POT_EMPTY:
            status = code - CellCode.POT
            onions = POT_EMPTY - status if status > POT_FULL else 3
            cooked = 0 if status > POT_FULL else POT_FULL - status
            objects[str(tuple(xy(cell)))] = {
                "name": "soup",
                "position": xy(cell),
                "state": ["onion", onions, cooked],
            }
    return {"players": players, "objects": objects}


def overcooked_ai_action(action: int):
    """An `Action` id in overcooked_ai's notation: [dx, dy] or 'INTERACT'."""
    if action == Action.INTERACT:
        return "INTERACT"
    if action == Action.STAY:
        return [0, 0]
    return DIRECTION_XY[action].tolist()


def carroll_frame(games: list[dict]):
    """The games as one DataFrame with Carroll et al.'s trials columns, one row per step."""
    import pandas as pd

    columns: dict[str, list] = {
        k: []
        for k in (
            "state", "joint_action", "reward", "time_left", "score", "time_elapsed",
            "cur_gameloop", "layout", "layout_name", "trial_id", "player_0_id", "player_1_id",
            "player_0_is_human", "player_1_is_human", "workerid_num", "next_state",
            "reward_norm", "round_num", "round_type",
        )
    }  # fmt: skip
    for g in games:
        layout = get_layout(g["layout"])
        ids = [g["participant"], g["participant"]]
        ids[1 - g["human_seat"]] = g["agent_name"]
        score = 0.0
        states = [repr(overcooked_ai_state(s, layout)) for s in g["states"]]
        for t, row in enumerate(g["step_rows"]):
            reward = float(row[7])
            columns["state"].append(states[t])
            columns["next_state"].append(states[t + 1])
            columns["joint_action"].append(repr([overcooked_ai_action(row[1]),
                                                 overcooked_ai_action(row[2])]))  # fmt: skip
            columns["reward"].append(reward)
            columns["reward_norm"].append(reward)
            score += reward
            columns["score"].append(score)
            columns["time_elapsed"].append(t * g["tick_s"])
            columns["time_left"].append((g["steps"] - t) * g["tick_s"])
            columns["cur_gameloop"].append(t)
            columns["layout"].append(repr(list(layout.rows)))
            columns["layout_name"].append(_DATA_NAME[layout.name])
            columns["trial_id"].append(f"{g['study']}-{g['id']}")
            columns["player_0_id"].append(ids[0])
            columns["player_1_id"].append(ids[1])
            columns["player_0_is_human"].append(g["human_seat"] == 0)
            columns["player_1_is_human"].append(g["human_seat"] == 1)
            columns["workerid_num"].append(int(g["id"]))
            columns["round_num"].append(int(g["game_index"]))
            columns["round_type"].append("main")
    text = {"state", "next_state", "joint_action", "layout", "layout_name", "trial_id",
            "player_0_id", "player_1_id", "round_type"}  # fmt: skip
    frame = pd.DataFrame(
        {k: pd.Series(v, dtype=object) if k in text else np.asarray(v) for k, v in columns.items()}
    )
    # plain object labels: what Carroll's pickles hold and what `humandata.read_pickle` loads
    frame.columns = pd.Index(list(frame.columns), dtype=object)
    return frame


def export_carroll(
    db_path: str | Path, out_dir: str | Path, split: str = "train", study=None, include_short=False
) -> tuple[int, Path]:
    """Write the games as ``out_dir/human_data/clean_<split>_trials.pickle`` and convert it with
    ahtbench's own converter into ``human-<split>-v1.npz`` beside it.

    Returns:
        (number of games, the .npz path).
    """
    if split not in humandata.SPLITS:
        raise UserError(f"--split must be train or test, got {split!r}")
    with contextlib.closing(_open(db_path)) as db:
        games = exported_games(db, study, include_short)
    if not games:
        raise UserError(
            f"no complete games{f' of study {study}' if study else ''} in {db_path}"
            + ("" if include_short else " (games shorter than 400 steps need --include-short)")
        )
    folder = Path(out_dir) / "human_data"
    folder.mkdir(parents=True, exist_ok=True)
    pickle_path = folder / f"clean_{split}_trials.pickle"
    carroll_frame(games).to_pickle(pickle_path)
    npz = folder / f"human-{split}-v{humandata.FORMAT_VERSION}.npz"
    humandata.convert_frame(humandata.read_pickle(pickle_path), npz, sha256_file(pickle_path))
    return len(games), npz
