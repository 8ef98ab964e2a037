"""Shortest walks on a kitchen's floor, precomputed per layout for scripted players.

For every tile t that can be interacted with and every floor cell s, `PathTables` holds how many
steps a player on s needs before it can interact with t (walk to a floor cell next to t, turn to
face it) and the first action of such a walk. The other player is ignored: a blocked scripted
player handles collisions itself.
"""

from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass

import numpy as np

from ahtbench.overcooked.engine import DIRECTION_XY, Action
from ahtbench.overcooked.layouts import Layout, Tile

UNREACHABLE = 10_000


@dataclass(frozen=True)
class PathTables:
    """Attributes:
    steps: (H*W, H*W) int64: steps[t, s] moves from floor cell s until the player stands next
        to tile t (not counting the turn to face it); UNREACHABLE where t cannot be reached.
    first_action: (H*W, H*W) int64: the `Action` to take on s to get closer to t: a move, or,
        once next to t, the move that turns the player towards t (it does not move, since t is
        not floor). INTERACT is never stored here: whether the player already faces t depends on
        its facing, which `action_towards` checks.
    """

    steps: np.ndarray
    first_action: np.ndarray
    facing_delta: np.ndarray


@functools.cache
def path_tables(layout: Layout) -> PathTables:
    w, n = layout.width, layout.n_cells
    floor = layout.tiles == Tile.FLOOR
    deltas = DIRECTION_XY[:, 1] * w + DIRECTION_XY[:, 0]
    steps = np.full((n, n), UNREACHABLE, np.int64)
    first = np.full((n, n), Action.STAY, np.int64)
    for target in np.flatnonzero(~floor):
        queue: deque[int] = deque()
        for d, delta in enumerate(deltas):
            s = target - delta  # standing on s and facing d reaches the target
            if 0 <= s < n and floor[s] and _adjacent(s, target, w):
                steps[target, s] = 0
                first[target, s] = d
                queue.append(s)
        while queue:
            s = queue.popleft()
            for d, delta in enumerate(deltas):
                prev = s - delta  # from prev, moving in direction d leads to s
                if (
                    0 <= prev < n
                    and floor[prev]
                    and _adjacent(prev, s, w)
                    and steps[target, prev] == UNREACHABLE
                ):
                    steps[target, prev] = steps[target, s] + 1
                    first[target, prev] = d
                    queue.append(prev)
    for t in (steps, first, deltas):
        t.setflags(write=False)
    return PathTables(steps=steps, first_action=first, facing_delta=deltas)


def _adjacent(a: int, b: int, w: int) -> bool:
    ax, ay, bx, by = a % w, a // w, b % w, b // w
    return abs(ax - bx) + abs(ay - by) == 1


def action_towards(
    tables: PathTables, pos: np.ndarray, facing: np.ndarray, target: np.ndarray
) -> np.ndarray:
    """The next action of each game's player to interact with its target tile.

    Args:
        pos, facing, target: (B,) int64 flat cell of the player, its `Direction`, flat target tile.

    Returns:
        (B,) int64 actions: INTERACT when next to and facing the target, else a move/turn
        (STAY where the target is unreachable).
    """
    action = tables.first_action[target, pos]
    facing_it = (tables.steps[target, pos] == 0) & (pos + tables.facing_delta[facing] == target)
    return np.where(facing_it, Action.INTERACT, action)
