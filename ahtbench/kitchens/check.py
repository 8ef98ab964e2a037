"""Whether a kitchen is playable and what it offers: reach of every station, passing, solo play.

A kitchen is playable when each cook, from its start cell, can get at an onion pile, a dish
pile, a pot and a serving spot: on its own floor, or through the other cook across a counter
that both can reach (forced_coordination's left cook gets its soups to the pot that way). The
check is breadth-first search on the grid, cheap enough to run on every kitchen a command meets.

The solo delivery is the shortest plan of one cook whose partner stays on its start cell:
three onions into one pot, a dish, the soup, the serving spot, with the pot's cooking time and
the best starting direction. Where no cook has one, the kitchen forces the two to pass items.
"""

from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass

from ahtbench.overcooked.engine import DIRECTION_XY, ONIONS_PER_SOUP, POT_FULL
from ahtbench.overcooked.layouts import Layout, LayoutError, Tile

# The pot counts down from POT_FULL at the end of the step that brings its third onion, so a
# plate taken POT_FULL steps after that step finds the soup ready.
COOK_STEPS = POT_FULL
STATIONS = (
    (Tile.ONION_PILE, "an onion pile"),
    (Tile.PLATE_PILE, "a dish pile"),
    (Tile.POT, "a pot"),
    (Tile.SERVING, "a serving spot"),
)


# The largest kitchen side: the scripted partners plan on tables of (cells)^3 entries
# (`ahtbench.scripted.tables`) of 9 bytes each: 1.7 GB per process at 24 x 24.
MAX_SIDE = 24


class KitchenError(LayoutError):
    """A grid that parses but cannot be played: a station out of reach, a walled-in start."""


@dataclass(frozen=True)
class KitchenReport:
    """What `check` found.

    Attributes:
        layout: the kitchen checked.
        problem: one line naming what makes it unplayable, or None when it is playable.
        shared_floor: both cooks stand on one connected floor.
        handover_counters: empty counters that both cooks can reach (for passing items).
        solo_steps: per cook (seat 0, seat 1), the steps of its shortest solo delivery with the
            partner standing still on its start, or None where it has none.
    """

    layout: Layout
    problem: str | None
    shared_floor: bool
    handover_counters: int
    solo_steps: tuple[int | None, int | None]

    @property
    def playable(self) -> bool:
        return self.problem is None

    @property
    def solo(self) -> bool:
        """One cook can deliver alone (with the other standing on its start cell)."""
        return any(s is not None for s in self.solo_steps)

    @property
    def shortest_solo(self) -> int | None:
        steps = [s for s in self.solo_steps if s is not None]
        return min(steps) if steps else None

    def summary(self) -> str:
        """One line: playable or not, and what the kitchen offers."""
        name = f"{self.layout.name} ({self.layout.height}x{self.layout.width})"
        if self.problem:
            return f"{name}: unplayable: {self.problem}"
        floor = "one shared floor" if self.shared_floor else "two separate floors"
        if self.solo:
            seats = " and ".join(
                f"cook {i + 1}" for i, s in enumerate(self.solo_steps) if s is not None
            )
            play = (
                f"one cook can deliver alone ({seats}); shortest solo delivery "
                f"{self.shortest_solo} steps"
            )
        else:
            play = "no cook can deliver alone: the two must pass items"
        return (
            f"{name}: playable; {floor}, {self.handover_counters} counters both cooks reach; {play}"
        )


def check(layout: Layout, solo: bool = True) -> KitchenReport:
    """Check one kitchen (already parsed, so its symbols and shape are valid).

    Args:
        solo: also search each cook's solo delivery (else `solo_steps` is (None, None)).
    """
    blocked = [{layout.starts[1]}, {layout.starts[0]}]  # for solo play: the partner stands still
    regions = [_floor_region(layout, start) for start in layout.starts]
    touched = [_touching(layout, region) for region in regions]
    shared_floor = layout.starts[1] in regions[0]
    handover = touched[0] & touched[1] & set(layout.cells_of(Tile.COUNTER).tolist())
    problem = _problem(layout, regions, touched, bool(handover) or shared_floor)
    solo: list[int | None] = [None, None]
    if problem is None and solo:
        for seat in (0, 1):
            solo[seat] = solo_delivery_steps(layout, seat, blocked[seat])
    return KitchenReport(layout, problem, shared_floor, len(handover), (solo[0], solo[1]))


def require_playable(layout: Layout) -> Layout:
    """The layout itself when it is playable.

    Raises:
        KitchenError: one line naming what is wrong.
    """
    report = check(layout)
    if report.problem:
        raise KitchenError(f"kitchen {layout.name!r} is unplayable: {report.problem}")
    return layout


def _where(layout: Layout, cell: int) -> str:
    return f"row {cell // layout.width}, column {cell % layout.width}"


def _problem(
    layout: Layout, regions: list[set[int]], touched: list[set[int]], can_pass: bool
) -> str | None:
    if max(layout.height, layout.width) > MAX_SIDE:
        return (
            f"it is {layout.height} x {layout.width} cells; kitchens may be at most {MAX_SIDE} "
            f"x {MAX_SIDE} (the scripted partners' path tables grow with the cube of the cells)"
        )
    for seat, start in enumerate(layout.starts):
        if len(regions[seat]) == 1 and not (touched[seat] - set(layout.cells_of(Tile.COUNTER))):
            return (
                f"cook {seat + 1}'s start '{seat + 1}' ({_where(layout, start)}) is walled in by "
                "counters: it can neither move nor reach a station"
            )
    for tile, what in STATIONS:
        cells = set(layout.cells_of(tile).tolist())
        if not cells & (touched[0] | touched[1]):
            kind = what.split(" ", 1)[1]
            return f"no cook can reach {what}: every {kind} is walled in by counters"
    for seat in (0, 1):
        partner = 1 - seat
        for tile, what in STATIONS:
            cells = set(layout.cells_of(tile).tolist())
            if cells & touched[seat]:
                continue
            if can_pass and cells & touched[partner]:
                continue
            how = "" if can_pass else ", and no counter lets it pass items to the other cook"
            start = _where(layout, layout.starts[seat])
            return f"cook {seat + 1} (start {start}) cannot reach {what}{how}"
    return None


@functools.cache
def _grid_neighbours(layout: Layout) -> tuple[tuple[tuple[int, int], ...], ...]:
    """Per flat cell, its (direction, neighbour cell) pairs inside the grid."""
    width, height = layout.width, layout.height
    out = []
    for cell in range(layout.n_cells):
        x, y = cell % width, cell // width
        out.append(
            tuple(
                (d, (y + int(dy)) * width + x + int(dx))
                for d, (dx, dy) in enumerate(DIRECTION_XY)
                if 0 <= x + int(dx) < width and 0 <= y + int(dy) < height
            )
        )
    return tuple(out)


def _neighbours(layout: Layout, cell: int) -> tuple[tuple[int, int], ...]:
    return _grid_neighbours(layout)[cell]


def _floor_region(layout: Layout, start: int, blocked: set[int] = frozenset()) -> set[int]:
    """Floor cells connected to `start` (4-neighbourhood), avoiding `blocked` cells."""
    floor = layout.tiles == Tile.FLOOR
    seen, queue = {start}, deque([start])
    while queue:
        cell = queue.popleft()
        for _, nxt in _neighbours(layout, cell):
            if floor[nxt] and nxt not in seen and nxt not in blocked:
                seen.add(nxt)
                queue.append(nxt)
    return seen


def _touching(layout: Layout, region: set[int]) -> set[int]:
    """Non-floor cells next to a cell of `region`: what a cook on that floor can interact with."""
    floor = layout.tiles == Tile.FLOOR
    return {n for cell in region for _, n in _neighbours(layout, cell) if not floor[n]}


# --- the solo delivery: a breadth-first search over (cell, facing) through the plan's stages ---


def _walk(
    layout: Layout, sources: dict[tuple[int, int], int], targets: set[int], blocked: set[int]
) -> dict[tuple[int, int], int]:
    """Earliest time each (cell, facing) state facing a target has interacted with it.

    Args:
        sources: (floor cell, `Direction`) -> time the cook is there (its actions so far).
        targets: flat cells of the tiles to interact with.
        blocked: floor cells the cook may not enter (the partner's).

    Returns:
        (cell, facing) -> time after the interact action, for states that face a target.
    """
    floor = (layout.tiles == Tile.FLOOR).tolist()
    neighbours = _grid_neighbours(layout)
    best: dict[tuple[int, int], int] = {}
    by_time = sorted(sources.items(), key=lambda kv: kv[1])
    queue: deque[tuple[tuple[int, int], int]] = deque()
    pending = deque(by_time)
    while queue or pending:
        # sources join the breadth-first frontier in order of their times
        if pending and (not queue or pending[0][1] <= queue[0][1]):
            state, t = pending.popleft()
        else:
            state, t = queue.popleft()
        if state in best:
            continue
        best[state] = t
        cell = state[0]
        for d, nxt in neighbours[cell]:
            moves = floor[nxt] and nxt not in blocked
            following = (nxt, d) if moves else (cell, d)
            if following not in best:
                queue.append((following, t + 1))
    # the cook faces a target when one of its cell's neighbours in its facing is one
    faced = {(cell, d): nxt for cell in range(layout.n_cells) for d, nxt in neighbours[cell]}
    return {s: t + 1 for s, t in best.items() if faced.get(s) in targets}


def solo_delivery_steps(layout: Layout, seat: int, blocked: set[int] = frozenset()) -> int | None:
    """Steps of the shortest solo delivery of cook `seat` (0 or 1), or None where it has none.

    The plan: three onions into one pot, then a dish (fetched while the soup cooks), the soup,
    and a serving spot; the cook starts facing its best direction, `blocked` cells are never
    entered.
    """
    start = layout.starts[seat]
    cells = {t: set(layout.cells_of(t).tolist()) for t, _ in STATIONS}
    best: int | None = None
    for pot in sorted(cells[Tile.POT]):
        states = {(start, d): 0 for d in range(len(DIRECTION_XY))}
        for _ in range(ONIONS_PER_SOUP):
            states = _walk(layout, states, cells[Tile.ONION_PILE], blocked)
            states = _walk(layout, states, {pot}, blocked)
        for filled, t3 in states.items():
            with_dish = _walk(layout, {filled: t3}, cells[Tile.PLATE_PILE], blocked)
            at_pot = _walk(layout, with_dish, {pot}, blocked)
            # the interact that takes the soup waits for it: COOK_STEPS steps after the third onion
            soup = {s: max(t, t3 + COOK_STEPS) for s, t in at_pot.items()}
            served = _walk(layout, soup, cells[Tile.SERVING], blocked)
            if served:
                fastest = min(served.values())
                best = fastest if best is None else min(best, fastest)
    return best


def counters_in_reach(layout: Layout) -> int:
    """Empty counters that at least one cook can reach (where items can be put down)."""
    touched = set()
    for start in layout.starts:
        touched |= _touching(layout, _floor_region(layout, start))
    return len(touched & set(layout.cells_of(Tile.COUNTER).tolist()))
