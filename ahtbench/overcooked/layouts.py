"""Kitchen layouts: grid text parsed into a checked, frozen `Layout`, and the five classic kitchens.

Grid symbols follow overcooked_ai: ``X`` counter, ``O`` onion pile, ``P`` pot, ``D`` dish (plate)
pile, ``S`` serving spot, ``1``/``2`` the start cells of player 0 and player 1, space = floor.
The five classic kitchens have the geometry and start cells of JaxMARL 0.2.0's
``overcooked_layouts`` (which differ from overcooked_ai's start cells in some kitchens).
"""

from __future__ import annotations

import ast
import difflib
import functools
import hashlib
import re
import textwrap
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ahtbench.errors import UserError
from ahtbench.native import cache_dir


class Tile(IntEnum):
    """What a grid cell is, independent of what lies on it."""

    FLOOR = 0
    COUNTER = 1
    ONION_PILE = 2
    PLATE_PILE = 3
    POT = 4
    SERVING = 5


SYMBOL_TO_TILE = {
    " ": Tile.FLOOR,
    "1": Tile.FLOOR,
    "2": Tile.FLOOR,
    "X": Tile.COUNTER,
    "O": Tile.ONION_PILE,
    "D": Tile.PLATE_PILE,
    "P": Tile.POT,
    "S": Tile.SERVING,
}
TILE_TO_SYMBOL = {
    Tile.FLOOR: " ",
    Tile.COUNTER: "X",
    Tile.ONION_PILE: "O",
    Tile.PLATE_PILE: "D",
    Tile.POT: "P",
    Tile.SERVING: "S",
}

# Symbols that people bring from other Overcooked ports, with the fix to suggest.
_FOREIGN_SYMBOLS = {
    "W": "JaxMARL's wall: write 'X'",
    "A": "JaxMARL's agent: write '1' and '2'",
    "B": "JaxMARL's plate pile: write 'D'",
    "T": "tomatoes are not part of classic Overcooked",
    "3": "ahtbench kitchens have exactly two players, '1' and '2'",
    "4": "ahtbench kitchens have exactly two players, '1' and '2'",
}


class LayoutError(UserError, ValueError):
    """A grid that does not describe a playable two-player kitchen."""


@dataclass(frozen=True)
class Layout:
    """A kitchen: its grid rows and name. Hashable, so per-layout tables can be cached on it.

    Cells are addressed either as (x, y) with x the column and y the row, or flat as y * width + x.
    """

    name: str
    rows: tuple[str, ...]

    def __post_init__(self) -> None:
        _check(self.rows, self.name)

    @property
    def height(self) -> int:
        return len(self.rows)

    @property
    def width(self) -> int:
        return len(self.rows[0])

    @property
    def n_cells(self) -> int:
        return self.height * self.width

    @functools.cached_property
    def tiles(self) -> np.ndarray:
        """(H * W,) uint8 `Tile` code of every cell, flat index y * W + x."""
        flat = [SYMBOL_TO_TILE[s] for row in self.rows for s in row]
        tiles = np.array(flat, dtype=np.uint8)
        tiles.setflags(write=False)
        return tiles

    @functools.cached_property
    def starts(self) -> tuple[int, int]:
        """Flat cell index of player 0's and player 1's start cell."""
        text = "".join(self.rows)
        return text.index("1"), text.index("2")

    def cells_of(self, tile: Tile) -> np.ndarray:
        """Flat indices (ascending) of every cell of one tile kind."""
        return np.flatnonzero(self.tiles == tile)

    @property
    def grid(self) -> str:
        return "\n".join(self.rows)

    def __str__(self) -> str:
        return self.grid


def parse_grid(text: str, name: str = "custom") -> Layout:
    """Parse overcooked_ai-style grid text into a `Layout`.

    Blank lines before and after the grid are ignored and common indentation is removed, so
    indented grids in Python strings work; spaces inside a row are floor.

    Raises:
        LayoutError: the grid is malformed; the message names the row and column.
    """
    lines = textwrap.dedent(text.replace("\r", "")).split("\n")
    lines = [line if line.strip() else "" for line in lines]
    while lines and not lines[0]:
        lines.pop(0)
    while lines and not lines[-1]:
        lines.pop()
    return Layout(name=name, rows=tuple(lines))


def _check(rows: tuple[str, ...], name: str) -> None:
    where = f"layout {name!r}"
    if not rows:
        raise LayoutError(f"{where} is empty: write one grid row per line")
    width = len(rows[0])
    for r, row in enumerate(rows):
        if not row:
            raise LayoutError(f"{where}: row {r} is blank; a grid has no blank rows inside it")
        if len(row) != width:
            raise LayoutError(
                f"{where}: row {r} has {len(row)} cells but row 0 has {width}; "
                "every row must have the same length"
            )
        for c, symbol in enumerate(row):
            if symbol not in SYMBOL_TO_TILE:
                hint = _FOREIGN_SYMBOLS.get(symbol, "use X O P D S 1 2 or space")
                raise LayoutError(
                    f"{where}: unknown symbol {symbol!r} at row {r}, column {c} ({hint})"
                )
    found = {
        s: [(r, c) for r, row in enumerate(rows) for c, x in enumerate(row) if x == s]
        for s in "12OPDS"
    }
    for start in "12":
        if not found[start]:
            raise LayoutError(f"{where}: no start cell {start!r} for player {int(start) - 1}")
        if len(found[start]) > 1:
            cells = ", ".join(f"row {r}, column {c}" for r, c in found[start])
            raise LayoutError(f"{where}: start cell {start!r} appears more than once ({cells})")
    for symbol, what in (
        ("P", "pot"),
        ("S", "serving spot"),
        ("O", "onion pile"),
        ("D", "dish pile"),
    ):
        if not found[symbol]:
            raise LayoutError(f"{where}: no {what} {symbol!r}; a kitchen needs at least one")
    last_r, last_c = len(rows) - 1, width - 1
    for r, row in enumerate(rows):
        for c, symbol in enumerate(row):
            if SYMBOL_TO_TILE[symbol] == Tile.FLOOR and (r in (0, last_r) or c in (0, last_c)):
                raise LayoutError(
                    f"{where}: floor {symbol!r} at row {r}, column {c} lies on the grid's edge; "
                    "the floor must be enclosed by counters or other tiles"
                )


# names that can only be meant as files (a layout name has neither)
GRID_SUFFIXES = (".txt", ".layout", ".grid")


def load_layout_file(path: str | Path) -> Layout:
    """Read a user layout: plain grid text, or an overcooked_ai ``.layout`` dict with "grid"."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise LayoutError(f"cannot read layout file {str(path)!r}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise LayoutError(
            f"layout file {str(path)!r} is not text: write one grid row per line (see "
            "docs/kitchens.md)"
        ) from None
    if text.lstrip().startswith("{"):
        try:
            spec = ast.literal_eval(text)
            # overcooked_ai strips every grid row (its files indent all rows but the first).
            text = "\n".join(row.strip() for row in spec["grid"].split("\n"))
        except (ValueError, SyntaxError, KeyError, TypeError):
            raise LayoutError(
                f"layout file {str(path)!r} looks like an overcooked_ai dict but has no "
                'readable "grid" entry'
            ) from None
    return parse_grid(text, name=path.stem)


CLASSIC_GRIDS = {
    "cramped_room": """
        XXPXX
        O1 2O
        X   X
        XDXSX
    """,
    "asymmetric_advantages": """
        XXXXXXXXX
        O XSXOX S
        X   P   X
        X 1 P2  X
        XXXDXDXXX
    """,
    "coordination_ring": """
        XXXPX
        X 1 P
        D2X X
        O   X
        XOSXX
    """,
    "forced_coordination": """
        XXXPX
        O X2P
        O1X X
        D X X
        XXXSX
    """,
    "counter_circuit": """
        XXXPPXXX
        X 1    X
        D XXXX S
        X     2X
        XXXOOXXX
    """,
}

LAYOUTS: MappingProxyType[str, Layout] = MappingProxyType(
    {name: parse_grid(grid, name) for name, grid in CLASSIC_GRIDS.items()}
)
ALIASES: MappingProxyType[str, str] = MappingProxyType(
    {
        "asymm_advantages": "asymmetric_advantages",
        "coord_ring": "coordination_ring",
        "forced_coord": "forced_coordination",
        "random0": "forced_coordination",
        "random3": "counter_circuit",
    }
)


def get_layout(name_or_path: str | Layout) -> Layout:
    """A classic layout by name or alias, or a user layout from a file path.

    Raises:
        LayoutError: unknown name (the message lists the available ones) or a malformed file.
    """
    if isinstance(name_or_path, Layout):
        return name_or_path
    key = ALIASES.get(name_or_path, name_or_path)
    if key in LAYOUTS:
        return LAYOUTS[key]
    if Path(name_or_path).is_file():
        return load_layout_file(name_or_path)
    kitchen = registered_kitchen(name_or_path)
    if kitchen is not None:
        return kitchen
    if Path(name_or_path).suffix in GRID_SUFFIXES or "/" in name_or_path:
        raise LayoutError(f"layout file {name_or_path!r} does not exist")
    close = difflib.get_close_matches(name_or_path, [*LAYOUTS, *ALIASES], n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise LayoutError(
        f"unknown layout {name_or_path!r}: {hint}available: {', '.join(LAYOUTS)} "
        "(or a path to a grid file)"
    )


# --- custom kitchens, by name ----------------------------------------------------------------
# A custom kitchen that a command evaluates or trains on is registered under
# ``<file stem>_<first 8 hex digits of its content sha256>`` and its grid kept in the cache, so
# that every process (evaluation workers, the sandboxed submission, trainers) resolves that name
# with `get_layout` as it resolves a classic one. `ahtbench.kitchens.registry` writes them.
KITCHEN_NAME = re.compile(r"^[a-z0-9_]+_[0-9a-f]{8}$")


def grid_sha256(rows: tuple[str, ...]) -> str:
    """sha256 of a grid's rows (one line each): a kitchen's content hash, whatever its name."""
    return hashlib.sha256(("\n".join(rows) + "\n").encode()).hexdigest()


def kitchen_grid_path(name: str) -> Path:
    """Where the grid of the custom kitchen `name` is kept."""
    return cache_dir() / "kitchens" / name / "grid.txt"


def registered_kitchen(name: str) -> Layout | None:
    """The registered custom kitchen of that name, or None where there is none.

    Raises:
        LayoutError: its kept grid no longer matches the hash in its name.
    """
    if not KITCHEN_NAME.match(name):
        return None
    path = kitchen_grid_path(name)
    if not path.is_file():
        return None
    return _kept_kitchen(str(path), name)


@functools.lru_cache(maxsize=64)
def _kept_kitchen(path: str, name: str) -> Layout:
    """The kept grid, parsed once per process: its content is pinned by the hash in its name."""
    layout = parse_grid(Path(path).read_text(), name)
    if not grid_sha256(layout.rows).startswith(name.rsplit("_", 1)[1]):
        raise LayoutError(
            f"the kept grid of kitchen {name!r} ({path}) differs from its hash; delete that "
            "folder and run the command on the grid file again"
        )
    return layout
