"""The Carroll et al. (2019) human-human Overcooked games: fetch, verify, convert to engine states.

The games ship inside the ``overcooked-ai==1.1.0`` source distribution on PyPI as two pandas
pickles, ``clean_train_trials.pickle`` and ``clean_test_trials.pickle`` (the train/test split of
Carroll et al.). `fetch` downloads that sdist with pip (never installs it), extracts the two
pickles, checks their sha256 and converts them once into ``human-{split}-v1.npz`` in the cache
(``~/.cache/ahtbench/human_data``, or ``$AHTBENCH_DATA/human_data``). Nothing here is committed.

Conversion choices (each one checked by ``ahtbench data check``, see `ahtbench.humans.replay`):

* Layouts: the data's grids (``layout`` column) have exactly the tiles of our classic layouts
  (`compare_grids`, checked at conversion); only the start cells differ (`start_cells`): same in
  coordination_ring, player 0 one row lower in cramped_room, the two players' sides swapped in
  asymmetric_advantages and forced_coordination (exactly swapped cells in the latter), and in
  counter_circuit the data's player 0 starts on our player 1's cell, its player 1 elsewhere. That
  matters nowhere here: every recorded state carries the players' positions, and the BC nets play
  either seat. ``random0`` is forced_coordination, ``random3`` counter_circuit.
* Positions ``[x, y]`` become flat cells ``y * W + x``; orientations ``[dx, dy]`` become the
  `Direction` with that vector; held ``onion``/``dish``/``soup`` become ONION/PLATE/SOUP.
* Objects on counters become COUNTER_ONION / COUNTER_PLATE / COUNTER_SOUP.
* A soup object ``['onion', n, cook_time]`` in a pot: with n < 3 onions the pot status is
  ``23 - n`` (JaxMARL's 22/21 for one/two onions); with 3 onions it is ``20 - min(cook_time, 20)``.
  In the old (2019) dynamics the third onion makes ``cook_time`` 0 and every step then adds one,
  so after the step of the third onion the recorded cook time is 1 and the soup is ready at 20;
  JaxMARL sets status 20 and counts down at the end of the same step (19 after it, ready at 0):
  ``20 - cook_time`` is the same clock. The data-collection (JavaScript) game let cook_time run
  past 20; human_aware_rl clips it to 20 for the same reason, and so do we.
* Actions ``[dx, dy]`` become moves (0 up (0,-1), 1 down (0,1), 2 right (1,0), 3 left (-1,0)),
  ``[0, 0]`` STAY (4), ``'INTERACT'`` INTERACT (5).
* Each state's ``time`` is its step index in the trial. The human games ran 180 s (about 1200
  steps) with no 400-step horizon, so the observation's urgency channel means nothing for them
  (the BC features leave it out).
"""

from __future__ import annotations

import ast
import hashlib
import os
import pickle
import shutil
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahtbench.errors import UserError
from ahtbench.hashing import sha256_file
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import POT_EMPTY, POT_FULL, Action, CellCode, Item, State
from ahtbench.overcooked.layouts import LAYOUTS, Layout, Tile, parse_grid

DATA_ENV = "AHTBENCH_DATA"
PACKAGE = "overcooked-ai==1.1.0"
SDIST = "overcooked_ai-1.1.0.tar.gz"
SPLITS = ("train", "test")
_MEMBER = "overcooked_ai-1.1.0/src/overcooked_ai_py/data/human_data/clean_{split}_trials.pickle"
# Observed on the PyPI sdist of overcooked-ai 1.1.0 (sha256 478bf319...ccddf).
PICKLE_SHA256 = {
    "train": "28659cfd09ee033d82b56bed905b239f078877e1b09d1f1b916e4bc0480ca4fa",
    "test": "59979552a053f1efe762de976f37dd83e269d70d19b67613c61e856c86705666",
}
FORMAT_VERSION = 1
# `content_sha256` of the converted splits: conversion is deterministic, so these pin it.
CONVERTED_SHA256 = {
    "train": "4ff216c3717178cbebf1f1905ef5bbc856af1615931b91e0017fdd57096fbd28",
    "test": "1ea1f23c90a0488df0c16bf96f8cdcc60a0fb6a636fa4199042492345f649a80",
}
# The data's layout names -> ours.
LAYOUT_NAMES = {
    "cramped_room": "cramped_room",
    "asymmetric_advantages": "asymmetric_advantages",
    "coordination_ring": "coordination_ring",
    "random0": "forced_coordination",
    "random3": "counter_circuit",
}
SOUP_COOK_TIME = 20  # old dynamics: a 3-onion soup is ready once cook_time reaches 20

_ITEM_NAMES = {"onion": Item.ONION, "dish": Item.PLATE, "soup": Item.SOUP}
_DIRECTIONS = {(0, -1): Action.UP, (0, 1): Action.DOWN, (1, 0): Action.RIGHT, (-1, 0): Action.LEFT}
_ACTIONS = {
    **{xy: int(a) for xy, a in _DIRECTIONS.items()},
    (0, 0): int(Action.STAY),
    "INTERACT": int(Action.INTERACT),
}


class HumanDataError(UserError):
    """The human data is missing, corrupt, or could not be fetched; the message says what to do."""


# -- where things live ---------------------------------------------------------------------------


def cache_dir() -> Path:
    """The ahtbench cache: ``$AHTBENCH_DATA`` if set, else ``~/.cache/ahtbench``."""
    root = os.environ.get(DATA_ENV)
    return Path(root).expanduser() if root else Path.home() / ".cache" / "ahtbench"


def data_dir() -> Path:
    return cache_dir() / "human_data"


def raw_path(split: str) -> Path:
    return data_dir() / f"clean_{split}_trials.pickle"


def converted_path(split: str) -> Path:
    return data_dir() / f"human-{split}-v{FORMAT_VERSION}.npz"


def _place_hint() -> str:
    return (
        f"run `ahtbench data fetch` where PyPI can be reached, or place "
        f"clean_train_trials.pickle and clean_test_trials.pickle (from {SDIST}, "
        f"src/overcooked_ai_py/data/human_data/) in {data_dir()}"
    )


def available() -> bool:
    """Whether both converted splits are in the cache (what tests marked `data` need)."""
    return all(converted_path(s).is_file() for s in SPLITS)


# -- fetch ---------------------------------------------------------------------------------------


def fetch(log: Callable[[str], None] = print, force: bool = False) -> dict[str, Path]:
    """Make sure both splits are in the cache, downloading and converting what is missing.

    Args:
        log: receives one line per thing done.
        force: convert again even when converted files exist.

    Returns:
        {split: path of the converted .npz}.

    Raises:
        HumanDataError: download failed, or a pickle's sha256 is not the recorded one.
    """
    data_dir().mkdir(parents=True, exist_ok=True)
    todo = [s for s in SPLITS if force or not converted_path(s).is_file()]
    missing = [s for s in todo if not _raw_ok(s)]
    if missing:
        _download_and_extract(missing, log)
    for split in todo:
        log(f"converting {split} split -> {converted_path(split)}")
        convert_split(split)
    for split in SPLITS:
        if split not in todo:
            log(f"{split} split already converted: {converted_path(split)}")
    return {s: converted_path(s) for s in SPLITS}


def _raw_ok(split: str) -> bool:
    path = raw_path(split)
    if not path.is_file():
        return False
    got = sha256_file(path)
    if got != PICKLE_SHA256[split]:
        raise HumanDataError(
            f"{path} has sha256 {got}, not the recorded {PICKLE_SHA256[split]}; delete it and "
            "run `ahtbench data fetch` again"
        )
    return True


def _download_and_extract(splits: list[str], log: Callable[[str], None]) -> None:
    downloads = cache_dir() / "downloads"
    downloads.mkdir(parents=True, exist_ok=True)
    sdist = downloads / SDIST
    if not sdist.is_file():
        log(f"downloading {PACKAGE} (source distribution, not installed) into {downloads}")
        cmd = [
            sys.executable,
            "-m",
            "pip",
            "download",
            "--no-deps",
            "--no-binary",
            ":all:",
            "--disable-pip-version-check",
            "-d",
            str(downloads),
            PACKAGE,
        ]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        except (OSError, subprocess.TimeoutExpired) as err:
            raise HumanDataError(f"could not run pip ({err}); {_place_hint()}") from None
        if done.returncode != 0 or not sdist.is_file():
            last = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
            raise HumanDataError(
                f"`pip download --no-deps {PACKAGE}` failed ({last[0].strip()}); {_place_hint()}"
            )
    with tarfile.open(sdist) as tar:
        for split in splits:
            member = _MEMBER.format(split=split)
            try:
                src = tar.extractfile(member)
            except KeyError:
                src = None
            if src is None:
                raise HumanDataError(f"{sdist} has no {member}; delete it and fetch again")
            with tempfile.NamedTemporaryFile(dir=data_dir(), delete=False) as tmp:
                shutil.copyfileobj(src, tmp)
            got = sha256_file(tmp.name)
            if got != PICKLE_SHA256[split]:
                os.unlink(tmp.name)
                raise HumanDataError(
                    f"{member} in {sdist} has sha256 {got}, not the recorded "
                    f"{PICKLE_SHA256[split]}; delete {sdist} and fetch again"
                )
            os.chmod(tmp.name, 0o644)
            os.replace(tmp.name, raw_path(split))
            log(f"extracted {raw_path(split).name} (sha256 verified)")


# -- reading the pickles -------------------------------------------------------------------------

# The pickles hold a pandas DataFrame of strings and numbers, written by pandas 0.x / 1.x.
_ALLOWED = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("pandas.core.frame", "DataFrame"),
    ("pandas.core.internals.managers", "BlockManager"),
    ("pandas.core.indexes.base", "Index"),
    ("pandas.core.indexes.base", "_new_Index"),
    ("pandas.core.indexes.range", "RangeIndex"),
    # what pandas 2 / 3 write (`ahtbench data export-human --format carroll`): constructors only
    ("pandas", "DataFrame"),
    ("pandas", "Index"),
    ("pandas", "RangeIndex"),
    ("pandas._libs.internals", "_unpickle_block"),
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy.core.numeric", "_frombuffer"),
    ("builtins", "slice"),
}


class _DataFrameUnpickler(pickle.Unpickler):
    """Loads only the pandas/numpy classes a plain DataFrame needs (nothing that runs code), and
    maps pandas < 2's ``Int64Index`` (removed in pandas 2) onto ``Index``."""

    def find_class(self, module: str, name: str):
        if module == "pandas.core.indexes.numeric" and name in ("Int64Index", "Float64Index"):
            import pandas as pd

            return pd.Index
        if (module, name) not in _ALLOWED:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name} from human data")
        return super().find_class(module, name)


def read_pickle(path: str | Path):
    """The raw trials DataFrame (one row per step) of one pickle."""
    with open(path, "rb") as f:
        return _DataFrameUnpickler(f).load()


# -- conversion ----------------------------------------------------------------------------------


def compare_grids(layout_name: str, rows: list[str]) -> list[tuple[int, int, str, str]]:
    """Cells where a data grid differs from our classic layout, ignoring start cells.

    Args:
        layout_name: the data's name or ours.
        rows: the data's grid rows.

    Returns:
        [(x, y, data symbol, our symbol)]; empty when the kitchens are the same.
    """
    ours = LAYOUTS[LAYOUT_NAMES.get(layout_name, layout_name)]
    theirs = parse_grid("\n".join(rows), layout_name)
    if (theirs.height, theirs.width) != (ours.height, ours.width):
        return [(-1, -1, f"{theirs.width}x{theirs.height}", f"{ours.width}x{ours.height}")]
    w = ours.width
    diff = np.flatnonzero(theirs.tiles != ours.tiles)
    return [
        (int(i % w), int(i // w), theirs.rows[i // w][i % w], ours.rows[i // w][i % w])
        for i in diff
    ]


def pot_status(n_onions: int, cook_time: int) -> int:
    """JaxMARL's pot status for an old-dynamics soup ``['onion', n_onions, cook_time]``."""
    if n_onions < 3:
        return POT_EMPTY - n_onions
    return POT_FULL - min(cook_time, SOUP_COOK_TIME)


def start_cells(rows: list[str] | tuple[str, ...]) -> tuple[tuple[int, int], tuple[int, int]]:
    """(x, y) of the ``1`` and ``2`` start cells of a grid."""
    where = {s: (x, y) for y, row in enumerate(rows) for x, s in enumerate(row) if s in "12"}
    return where["1"], where["2"]


def action_id(json_action) -> int:
    """One recorded action (``[dx, dy]`` or ``'INTERACT'``) -> `Action` id."""
    key = json_action if isinstance(json_action, str) else tuple(json_action)
    return _ACTIONS[key]


def convert_state(d: dict, layout: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One recorded state dict -> (pos (2,), facing (2,), held (2,), cells (H*W,)) engine arrays.

    Raises:
        ValueError: an object the classic dynamics cannot represent (none occurs in the data).
    """
    w = layout.width
    pos = np.empty(2, np.int64)
    facing = np.empty(2, np.int64)
    held = np.zeros(2, np.int64)
    for i, p in enumerate(d["players"]):
        x, y = p["position"]
        pos[i] = y * w + x
        facing[i] = _DIRECTIONS[tuple(p["orientation"])]
        if "held_object" in p:
            held[i] = _ITEM_NAMES[p["held_object"]["name"]]
    cells = engine.rules(layout).initial_cells.copy()
    for obj in d["objects"].values():
        x, y = obj["position"]
        cell = y * w + x
        tile = layout.tiles[cell]
        if tile == Tile.COUNTER:
            cells[cell] = CellCode.COUNTER + _ITEM_NAMES[obj["name"]]
        elif tile == Tile.POT and obj["name"] == "soup" and obj["state"][0] == "onion":
            cells[cell] = CellCode.POT + pot_status(int(obj["state"][1]), int(obj["state"][2]))
        else:
            raise ValueError(f"cannot place {obj} on tile {Tile(tile).name} of {layout.name}")
    return pos, facing, held, cells


_FIELDS = ("pos", "facing", "held", "cells")


def _cook_clipped(d: dict) -> bool:
    """Whether a recorded state has a soup whose cook time ran past 20 (clipped to ready)."""
    return any(
        o["name"] == "soup" and o["state"][2] > SOUP_COOK_TIME
        for o in [
            *d["objects"].values(),
            *(p["held_object"] for p in d["players"] if "held_object" in p),
        ]
    )


def convert_split(split: str) -> Path:
    """Convert one verified pickle into the project format (see `load`); returns the .npz path."""
    return convert_frame(read_pickle(raw_path(split)), converted_path(split), PICKLE_SHA256[split])


def convert_frame(df, out: Path, source_sha256: str) -> Path:
    """Convert a trials DataFrame in Carroll et al.'s format into the project format at `out`.

    Layouts with no trials in `df` are left out. Where `df` has ``player_0_is_human`` and
    ``player_1_is_human`` columns (games of a person with an agent), they are kept as
    ``is_human``, so behaviour cloning learns from the people's actions only.
    """
    arrays: dict[str, np.ndarray] = {
        "format_version": np.array(FORMAT_VERSION),
        "source_sha256": np.array(source_sha256),
    }
    for data_name, name in LAYOUT_NAMES.items():
        layout = LAYOUTS[name]
        games = df[df["layout_name"] == data_name]
        if games.empty:
            continue
        grid = list(ast.literal_eval(games["layout"].iloc[0]))
        grid_diff = compare_grids(data_name, grid)
        if grid_diff:
            raise HumanDataError(f"the {data_name} grid differs from our {name}: {grid_diff}")
        rows: dict[str, list] = {
            f: [] for f in (*_FIELDS, "actions", "trial", "step", "reward", "cook_clipped")
        }
        final: dict[str, list] = {f: [] for f in _FIELDS}
        trial_ids = []
        for k, (worker, trial) in enumerate(games.groupby("workerid_num", sort=True)):
            trial = trial.sort_values("cur_gameloop")
            trial_ids.append(int(worker))
            for s in trial["state"]:
                d = ast.literal_eval(s)
                for f, a in zip(_FIELDS, convert_state(d, layout), strict=True):
                    rows[f].append(a)
                rows["cook_clipped"].append(_cook_clipped(d))
            last = convert_state(ast.literal_eval(trial["next_state"].iloc[-1]), layout)
            for f, a in zip(_FIELDS, last, strict=True):
                final[f].append(a)
            for joint in trial["joint_action"]:
                rows["actions"].append([action_id(a) for a in ast.literal_eval(joint)])
            if "player_0_is_human" in trial:
                rows.setdefault("is_human", []).extend(
                    zip(trial["player_0_is_human"], trial["player_1_is_human"], strict=True)
                )
            rows["trial"].extend([k] * len(trial))
            rows["step"].extend(trial["cur_gameloop"].astype(np.int64))
            rows["reward"].extend(trial["reward_norm"].astype(np.float32))
        dtypes = {
            "pos": np.int16,
            "facing": np.uint8,
            "held": np.uint8,
            "cells": np.uint8,
            "actions": np.uint8,
            "trial": np.int32,
            "step": np.int32,
            "reward": np.float32,
            "cook_clipped": bool,
            "is_human": bool,
        }
        for f, values in rows.items():
            arrays[f"{name}.{f}"] = np.asarray(values, dtype=dtypes[f])
        for f, values in final.items():
            arrays[f"{name}.final_{f}"] = np.asarray(values, dtype=dtypes[f])
        arrays[f"{name}.trial_ids"] = np.asarray(trial_ids, np.int64)
        arrays[f"{name}.grid"] = np.asarray(grid)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, out)
    return out


# -- loading -------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class HumanGames:
    """All recorded transitions of one layout in one split.

    Both seats are human in every trial; column j of `actions` is what seat j (player j) did.

    Attributes:
        layout: our classic layout.
        split: "train" or "test".
        states: N recorded states, ``time`` = step within the trial.
        next_states: the N recorded states after each transition.
        actions: (N, 2) int64 joint actions (`Action` ids) of player 0 and player 1.
        trial: (N,) int64 index into `trial_ids` of each transition's trial.
        step: (N,) int64 step within the trial (0 first).
        reward: (N,) float32 recorded sparse reward (20 per delivered soup).
        cook_clipped: (N,) bool: the recorded state had a soup cooked past 20 steps, which the
            conversion clips to ready (the collection game let the cook time run on).
        trial_ids: (T,) int64 the data's ``workerid_num`` of each trial.
        grid: the data's grid rows (overcooked_ai's, start cells included).
        is_human: (N, 2) bool, which seats a person played, for games of a person with an
            agent (`ahtbench data export-human`); None when both seats are people.
    """

    layout: Layout
    split: str
    states: State
    next_states: State
    actions: np.ndarray
    trial: np.ndarray
    step: np.ndarray
    reward: np.ndarray
    cook_clipped: np.ndarray
    trial_ids: np.ndarray
    grid: tuple[str, ...]
    is_human: np.ndarray | None = None

    @property
    def n_transitions(self) -> int:
        return self.actions.shape[0]

    @property
    def n_trials(self) -> int:
        return self.trial_ids.shape[0]

    def trial_rows(self, k: int) -> np.ndarray:
        return np.flatnonzero(self.trial == k)


def load(layout: str, split: str) -> HumanGames:
    """The converted human games of one layout (our name or the data's) and split.

    Raises:
        HumanDataError: the data is not in the cache yet (says what to run).
    """
    if split not in SPLITS:
        raise HumanDataError(f"unknown split {split!r}: use 'train' or 'test'")
    name = LAYOUT_NAMES.get(layout, layout)
    if name not in LAYOUTS or name not in LAYOUT_NAMES.values():
        raise HumanDataError(
            f"no human data for layout {layout!r}: there is data for "
            f"{', '.join(LAYOUT_NAMES.values())}"
        )
    path = converted_path(split)
    if not path.is_file():
        raise HumanDataError(f"the human data is not in {data_dir()}: {_place_hint()}")
    with np.load(path) as z:
        if int(z["format_version"]) != FORMAT_VERSION:
            raise HumanDataError(
                f"{path} is from another ahtbench version: run `ahtbench data fetch --force`"
            )
        a = {k.split(".", 1)[1]: z[k] for k in z.files if k.startswith(name + ".")}
    if not a:
        raise HumanDataError(f"{path} has no games of {name}")
    lay = LAYOUTS[name]
    i64 = {f: a[f].astype(np.int64) for f in ("pos", "facing", "held", "actions", "trial", "step")}
    fin = {f: a[f"final_{f}"] for f in _FIELDS}
    states = State(
        lay, i64["pos"], i64["facing"], i64["held"], a["cells"].astype(np.uint8), i64["step"]
    )
    # The state after row i is row i + 1 within a trial; after a trial's last row it is `final`.
    trial = i64["trial"]
    nxt = np.arange(1, trial.size + 1)
    last = np.append(trial[1:] != trial[:-1], True)
    nxt[last] = 0

    def after(f: str, dtype) -> np.ndarray:
        v = a[f].astype(dtype)[np.minimum(nxt, trial.size - 1)]
        v[last] = fin[f].astype(dtype)
        return v

    next_states = State(
        lay,
        after("pos", np.int64),
        after("facing", np.int64),
        after("held", np.int64),
        after("cells", np.uint8),
        i64["step"] + 1,
    )
    return HumanGames(
        lay,
        split,
        states,
        next_states,
        i64["actions"],
        trial,
        i64["step"],
        a["reward"],
        a["cook_clipped"],
        a["trial_ids"],
        tuple(str(r) for r in a["grid"]),
        a["is_human"].astype(bool) if "is_human" in a else None,
    )


def content_sha256(split: str) -> str:
    """sha256 over the converted arrays of one split, in key order (independent of zip metadata,
    so the same pickle always gives the same digest); what BC manifests record."""
    path = converted_path(split)
    if not path.is_file():
        raise HumanDataError(f"the human data is not in {data_dir()}: {_place_hint()}")
    digest = hashlib.sha256()
    with np.load(path) as z:
        for key in sorted(z.files):
            v = np.ascontiguousarray(z[key])
            digest.update(f"{key}:{v.dtype.str}:{v.shape}".encode())
            digest.update(v.tobytes())
    return digest.hexdigest()
