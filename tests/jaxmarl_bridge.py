"""Convert batched states between ahtbench's engine and JaxMARL 0.2.0's classic Overcooked.

Used only by the parity tests (the `parity` extra); ahtbench itself never imports JaxMARL.
"""

from __future__ import annotations

import warnings

import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import CellCode, Item
from ahtbench.overcooked.layouts import Layout, Tile

# JaxMARL's OBJECT_TO_INDEX for what players hold and counters carry.
JAX_ITEM = {Item.NOTHING: 1, Item.ONION: 3, Item.PLATE: 5, Item.SOUP: 9}
JAX_WALL, JAX_EMPTY, JAX_AGENT, JAX_POT = 2, 1, 10, 8
JAX_NAMES = {
    "cramped_room": "cramped_room",
    "asymmetric_advantages": "asymm_advantages",
    "coordination_ring": "coord_ring",
    "forced_coordination": "forced_coord",
    "counter_circuit": "counter_circuit",
}
PAD = 4  # JaxMARL pads its maze map by agent_view_size - 1


def make_env(layout: Layout, random_reset: bool = False):
    from jaxmarl.environments.overcooked import Overcooked, overcooked_layouts

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return Overcooked(
            layout=overcooked_layouts[JAX_NAMES[layout.name]], random_reset=random_reset
        )


def from_jax(layout: Layout, js) -> engine.State:
    """A JaxMARL State with a leading batch dim -> our State."""
    w, h = layout.width, layout.height
    agent_pos = np.asarray(js.agent_pos).astype(np.int64)  # (B, 2 agents, [x, y])
    inv = np.asarray(js.agent_inv).astype(np.int64)
    to_item = np.zeros(16, np.int64)
    for item, code in JAX_ITEM.items():
        to_item[code] = item
    maze = np.asarray(js.maze_map)[:, PAD : PAD + h, PAD : PAD + w].reshape(len(inv), h * w, 3)
    obj, status = maze[..., 0], maze[..., 2]
    cells = np.tile(engine.rules(layout).initial_cells, (len(inv), 1))
    counter = layout.tiles == Tile.COUNTER
    on_counter = np.select(
        [obj == 3, obj == 5, obj == 9],
        [CellCode.COUNTER_ONION, CellCode.COUNTER_PLATE, CellCode.COUNTER_SOUP],
        CellCode.COUNTER,
    )
    cells[:, counter] = on_counter[:, counter]
    pots = layout.tiles == Tile.POT
    cells[:, pots] = CellCode.POT + status[:, pots]
    return engine.State(
        layout=layout,
        pos=agent_pos[..., 1] * w + agent_pos[..., 0],
        facing=np.asarray(js.agent_dir_idx).astype(np.int64),
        held=to_item[inv],
        cells=cells.astype(np.uint8),
        time=np.asarray(js.step).astype(np.int64).reshape(-1),
    )


def to_jax(state: engine.State, template):
    """Our State -> a JaxMARL State, reusing `template` (a batched JaxMARL state of the same
    layout and batch size, e.g. from reset) for the static fields."""
    import jax.numpy as jnp

    layout = state.layout
    w, h, n = layout.width, layout.height, state.n_games
    maze = np.array(template.maze_map)
    inner = maze[:, PAD : PAD + h, PAD : PAD + w].reshape(n, h * w, 3)
    tiles = layout.tiles
    floor = tiles == Tile.FLOOR
    inner[:, floor] = (JAX_EMPTY, 0, 0)
    counter_vec = {
        CellCode.COUNTER: (JAX_WALL, 5, 0),
        CellCode.COUNTER_ONION: (3, 4, 0),
        CellCode.COUNTER_PLATE: (5, 6, 0),
        CellCode.COUNTER_SOUP: (9, 6, 0),
    }
    for code, vec in counter_vec.items():
        inner[(state.cells == code) & (tiles == Tile.COUNTER)] = vec
    pots = tiles == Tile.POT
    inner[:, pots, 2] = state.cells[:, pots] - CellCode.POT
    games = np.arange(n)
    for player in (0, 1):
        inner[games, state.pos[:, player]] = np.stack(
            [np.full(n, JAX_AGENT), np.full(n, 2 * player), state.facing[:, player]], axis=1
        )
    maze[:, PAD : PAD + h, PAD : PAD + w] = inner.reshape(n, h, w, 3)
    xy = np.stack([state.pos % w, state.pos // w], axis=-1)
    to_code = np.array([JAX_ITEM[Item(i)] for i in range(len(Item))])
    dir_vec = np.array([(0, -1), (0, 1), (1, 0), (-1, 0)], np.int8)
    return template.replace(
        agent_pos=jnp.asarray(xy, dtype=jnp.uint32),
        agent_dir_idx=jnp.asarray(state.facing, dtype=jnp.int32),
        agent_dir=jnp.asarray(dir_vec[state.facing]),
        agent_inv=jnp.asarray(to_code[state.held], dtype=template.agent_inv.dtype),
        maze_map=jnp.asarray(maze),
        step=jnp.asarray(state.time, dtype=template.step.dtype),
        done=jnp.asarray(state.time >= engine.HORIZON),
    )
