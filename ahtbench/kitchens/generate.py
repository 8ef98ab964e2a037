"""Random kitchens: a valid grid of a given size, the same one for the same seed and version.

A kitchen is drawn as counters around an open floor with a few counters scattered inside, and,
in about a third of the kitchens, a wall of counters down the middle that splits the floor in
two (the cooks must then pass items across it, as in forced_coordination). The two starts go on
distinct floor cells; floor that neither can walk to is made counter, and the stations (onion
piles, dish piles, pots, serving spots) go on counters next to the remaining floor, so every
station is one a cook can use; no start is the only cell from which a station can be used (an
idle partner would wall it off). A draw that `check` refuses is drawn again from the same
random stream, so every kitchen returned passes `check`; so is one where a cook could deliver
alone but the scripted chef does not (`chef_cooks_alone`): the chef is the score's reference
(R_ref), so a kitchen where it cannot cook has no scale.
"""

from __future__ import annotations

import numpy as np

from ahtbench.errors import UserError
from ahtbench.kitchens.check import MAX_SIDE, check
from ahtbench.overcooked.layouts import TILE_TO_SYMBOL, Layout, LayoutError, Tile, parse_grid

# Bump whenever a change of this module changes what a seed draws (2: the chef must cook alone
# where a solo delivery exists).
GENERATOR_VERSION = 2
MIN_SIDE = 4
_MAX_DRAWS = 10_000
_SPLIT_PROBABILITY = 1 / 3


def parse_size(text: str) -> tuple[int, int]:
    """``HxW`` (rows x columns) as (height, width).

    Raises:
        UserError: not two whole numbers in the allowed range.
    """
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise UserError(f"--size {text!r} is not HxW, e.g. 5x7 (rows x columns)")
    height, width = (int(p) for p in parts)
    for side, what in ((height, "height"), (width, "width")):
        if not MIN_SIDE <= side <= MAX_SIDE:
            raise UserError(
                f"--size {text!r}: the {what} must be from {MIN_SIDE} to {MAX_SIDE} cells"
            )
    return height, width


def generate(seed: int, height: int, width: int, name: str | None = None) -> Layout:
    """A random kitchen of `height` rows and `width` columns that passes `check`.

    Args:
        seed: any non-negative int; with `GENERATOR_VERSION` it fixes the kitchen.
        name: the layout's name (default ``generated_s<seed>_<H>x<W>``).

    Raises:
        UserError: a size out of range, or one where no draw is playable.
    """
    if seed < 0:
        raise UserError(f"--seed must be at least 0, got {seed}")
    parse_size(f"{height}x{width}")
    name = name or f"generated_s{seed}_{height}x{width}"
    rng = np.random.default_rng([GENERATOR_VERSION, seed, height, width])
    for _ in range(_MAX_DRAWS):
        rows = _draw(rng, height, width)
        if rows is None:
            continue
        try:
            layout = parse_grid("\n".join(rows), name)
        except LayoutError:
            continue
        report = check(layout)
        if report.playable and (not report.solo or chef_cooks_alone(layout, report)):
            return layout
    raise UserError(
        f"no playable {height}x{width} kitchen drawn for seed {seed}; try a larger size"
    )


def chef_cooks_alone(layout: Layout, report, games: int = 2, seed: int = 0) -> bool:
    """Whether the scripted chef, with a partner that never moves, delivers in every one of
    `games` games within three times the shortest solo delivery, from a seat whose `report`
    has one (seats tried from the shortest)."""
    from ahtbench.agent import IdleAgent
    from ahtbench.overcooked import engine
    from ahtbench.overcooked.observe import observe
    from ahtbench.scripted import ScriptedChef

    seats = sorted((steps, seat) for seat, steps in enumerate(report.solo_steps) if steps)
    for steps, seat in seats:
        agents = [ScriptedChef(layout), IdleAgent(layout)]
        if seat == 1:
            agents.reverse()
        state = engine.reset(layout, games, seed)
        for i, agent in enumerate(agents):
            agent.reset(games, seed + i)
        delivered = np.zeros(games)
        for _ in range(3 * steps):
            obs = observe(state)
            joint = np.stack([agents[0].act(obs[0]), agents[1].act(obs[1])], axis=1)
            state, reward, _, _ = engine.step(state, joint)
            delivered += reward
        if (delivered > 0).all():
            return True
    return False


def _draw(rng: np.random.Generator, height: int, width: int) -> list[str] | None:
    """One random grid as rows of symbols, or None where the draw leaves too little room."""
    grid = np.full((height, width), Tile.COUNTER, dtype=object)
    grid[1:-1, 1:-1] = Tile.FLOOR
    inner_h, inner_w = height - 2, width - 2
    if inner_w >= 3 and rng.random() < _SPLIT_PROBABILITY:
        grid[1:-1, 1 + int(rng.integers(1, inner_w - 1))] = Tile.COUNTER
    density = rng.uniform(0.0, 0.25)
    inside = rng.random((inner_h, inner_w)) < density
    grid[1:-1, 1:-1][inside] = Tile.COUNTER
    floor = [(int(r), int(c)) for r, c in np.argwhere(grid == Tile.FLOOR)]
    if len(floor) < 2:
        return None
    first, second = (floor[int(i)] for i in rng.choice(len(floor), size=2, replace=False))
    # floor that neither cook can walk to becomes counter, so that every station placed next to
    # the floor is one a cook can use
    reached = _flood(grid, first) | _flood(grid, second)
    for cell in floor:
        if cell not in reached:
            grid[cell] = Tile.COUNTER
    spots = [
        (int(r), int(c))
        for r, c in np.argwhere(grid == Tile.COUNTER)
        if any((r + dr, c + dc) in reached for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)))
    ]
    stations = [Tile.ONION_PILE, Tile.PLATE_PILE, Tile.POT, Tile.SERVING]
    stations += [stations[int(i)] for i in rng.integers(0, 4, size=int(rng.integers(0, 3)))]
    if len(spots) < len(stations):
        return None
    for index, tile in zip(rng.permutation(len(spots)), stations, strict=False):
        grid[spots[index]] = tile
    if _sole_access(grid, first) or _sole_access(grid, second):
        return None
    symbols = np.vectorize(lambda t: TILE_TO_SYMBOL[Tile(t)])(grid)
    symbols[first] = "1"
    symbols[second] = "2"
    return ["".join(row) for row in symbols]


def _sole_access(grid: np.ndarray, cell: tuple[int, int]) -> bool:
    """Whether `cell` is the only floor cell next to some station: a partner standing still on
    its start would wall that station off, so starts are never drawn there."""
    r, c = cell
    for sr, sc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
        if grid[sr, sc] in (Tile.FLOOR, Tile.COUNTER):
            continue
        around = [
            (sr + dr, sc + dc)
            for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0))
            if 0 <= sr + dr < grid.shape[0] and 0 <= sc + dc < grid.shape[1]
        ]
        if [p for p in around if grid[p] == Tile.FLOOR] == [cell]:
            return True
    return False


def _flood(grid: np.ndarray, start: tuple[int, int]) -> set[tuple[int, int]]:
    """Floor cells connected to `start`."""
    seen, todo = {start}, [start]
    while todo:
        r, c = todo.pop()
        for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if nxt not in seen and grid[nxt] == Tile.FLOOR:
                seen.add(nxt)
                todo.append(nxt)
    return seen
