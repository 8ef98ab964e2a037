"""Custom kitchens by name: a grid file becomes ``<stem>_<hash8>``, kept in the cache.

The name carries the kitchen's content hash, so two files with the same grid are one kitchen
(their results and partners are shared) and an edited grid is a new one. `get_layout` resolves
a registered name in any process (`ahtbench.overcooked.layouts.registered_kitchen`).
"""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Iterable
from pathlib import Path

from ahtbench.errors import UserError
from ahtbench.kitchens.check import require_playable
from ahtbench.overcooked.layouts import (
    LAYOUTS,
    Layout,
    get_layout,
    grid_sha256,
    kitchen_grid_path,
    registered_kitchen,
)

HASH_DIGITS = 8


def kitchen_name(stem: str, rows: tuple[str, ...]) -> str:
    """``<stem>_<hash8>``: the file stem in lowercase letters, digits and underscores."""
    slug = re.sub(r"[^a-z0-9_]+", "_", stem.lower()).strip("_")[:40] or "kitchen"
    return f"{slug}_{grid_sha256(rows)[:HASH_DIGITS]}"


def is_custom(name: str) -> bool:
    """Whether a layout name is a custom kitchen's (not one of the classic five)."""
    return name not in LAYOUTS


def register(layout: Layout) -> Layout:
    """The layout under its kitchen name, its grid kept in the cache; checked playable first.

    Raises:
        KitchenError: the kitchen is unplayable (one line naming the problem).
    """
    require_playable(layout)
    if registered_kitchen(layout.name) is not None:
        return layout
    name = kitchen_name(layout.name, layout.rows)
    path = kitchen_grid_path(name)
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        # written whole then renamed: a concurrent reader never sees half a grid
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".grid-")
        with os.fdopen(fd, "w") as f:
            f.write(layout.grid + "\n")
        os.replace(tmp, path)
    return Layout(name=name, rows=layout.rows)


def resolve(name_or_path: str) -> Layout:
    """A classic layout by name, or a custom kitchen (a grid file or a registered name),
    registered and checked playable.

    Raises:
        LayoutError: an unknown name, a malformed file or an unplayable kitchen.
    """
    layout = get_layout(name_or_path)
    if layout.name in LAYOUTS and layout is LAYOUTS[layout.name]:
        return layout
    return register(layout)


def resolve_all(names: Iterable[str]) -> tuple[Layout, ...]:
    """`resolve` of each, in order, duplicates dropped."""
    out: dict[str, Layout] = {}
    for name in names:
        layout = resolve(name)
        out.setdefault(layout.name, layout)
    return tuple(out.values())


def kitchen_dir(name: str) -> Path:
    """The cache folder of a registered custom kitchen (its grid, its partners)."""
    if registered_kitchen(name) is None:
        raise UserError(f"{name!r} is not a registered kitchen; pass its grid file instead")
    return kitchen_grid_path(name).parent
