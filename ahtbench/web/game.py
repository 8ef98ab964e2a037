"""One person-and-agent game on the real engine: the tick rule, what each step records, the frames.

The tick rule: the server steps the engine every `tick_s` seconds (default `DEFAULT_TICK_S`,
Carroll et al.'s collection rate: about 1200 steps in their 180 s games). At each tick the
person's action is the last key they sent since the previous tick (none: stay), and the agent's
is the answer it gave to the previous frame's observation within that tick (none: stay, and the
step is marked missed; an answer that comes later is played at the next tick, with its lag
recorded). So neither a slow person nor a slow agent ever holds up the game.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import HORIZON, State
from ahtbench.overcooked.layouts import Layout
from ahtbench.overcooked.observe import observe

DEFAULT_TICK_S = 0.15
DEFAULT_FPS = 1.0 / DEFAULT_TICK_S
# A tick is late when its frame leaves the server more than this share of a tick after its
# scheduled time (the person then sees the kitchen move unevenly).
LATE_SHARE = 0.25
NO_KEY = -1.0  # human_ms of a step in which the person pressed no key


def encode_state(state: State) -> bytes:
    """Game 0 of `state` as bytes: int16 pos (2), facing (2), held (2), then uint8 cells."""
    head = np.concatenate([state.pos[0], state.facing[0], state.held[0]]).astype("<i2")
    return head.tobytes() + np.asarray(state.cells[0], np.uint8).tobytes()


def decode_state(blob: bytes, layout: Layout, time: int) -> State:
    """The one-game `State` that `encode_state` wrote (its step count is `time`)."""
    head = np.frombuffer(blob[:12], "<i2").astype(np.int64)
    cells = np.frombuffer(blob[12:], np.uint8)
    if cells.size != layout.n_cells:
        raise ValueError(
            f"a recorded state has {cells.size} cells; {layout.name} has {layout.n_cells}"
        )
    return State(
        layout,
        head[0:2].reshape(1, 2),
        head[2:4].reshape(1, 2),
        head[4:6].reshape(1, 2),
        cells.reshape(1, -1).copy(),
        np.array([time], np.int64),
    )


@dataclass
class StepLog:
    """What every step of one game recorded; index t is the step from state t to state t + 1.

    Attributes:
        actions: joint actions, [player 0, player 1] per step.
        agent_missed: the agent gave no answer within the tick (its action was stay).
        agent_lag: steps between the observation the agent answered and the step that played
            its answer (0: on time; more for an agent slower than the tick).
        human_ms: ms from the frame the person saw to the key they pressed (`NO_KEY`: none).
        latency_ms: ms from the tick's scheduled time to its frame leaving the server.
        rewards: sparse reward of the step.
        states: `encode_state` of state 0 (after reset) and of the state after every step.
    """

    actions: list[tuple[int, int]] = field(default_factory=list)
    agent_missed: list[bool] = field(default_factory=list)
    agent_lag: list[int] = field(default_factory=list)
    human_ms: list[float] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    states: list[bytes] = field(default_factory=list)


class Game:
    """One game of `layout` between a person in `human_seat` and an agent in the other seat.

    Args:
        layout: the kitchen.
        seed: the engine's reset seed (start facings).
        human_seat: 0 or 1.
        steps: the episode length; `HORIZON` (400) unless a shorter practice or test game.
    """

    def __init__(self, layout: Layout, seed: int, human_seat: int, steps: int = HORIZON) -> None:
        if human_seat not in (0, 1):
            raise ValueError(f"human_seat must be 0 or 1, got {human_seat}")
        if not 1 <= steps <= HORIZON:
            raise ValueError(f"steps must lie in [1, {HORIZON}], got {steps}")
        self.layout = layout
        self.seed = int(seed)
        self.human_seat = human_seat
        self.agent_seat = 1 - human_seat
        self.steps = steps
        self.state = engine.reset(layout, 1, self.seed)
        self.obs = observe(self.state)
        self.score = 0.0
        self.shaped = np.zeros(2)
        self.log = StepLog(states=[encode_state(self.state)])

    @property
    def t(self) -> int:
        return len(self.log.actions)

    @property
    def done(self) -> bool:
        return self.t >= self.steps

    def agent_obs(self) -> np.ndarray:
        """(1, H, W, 26) uint8 copy of the agent seat's view of the current state."""
        return self.seat_obs(self.agent_seat)

    def seat_obs(self, seat: int) -> np.ndarray:
        """(1, H, W, 26) uint8 copy of one seat's view of the current state."""
        return self.obs[seat].copy()

    def step(
        self,
        human_action: int,
        agent_action: int,
        agent_missed: bool,
        human_ms: float,
        agent_lag: int = 0,
    ) -> float:
        """Advance one step with the two players' actions; returns the step's sparse reward."""
        if self.done:
            raise RuntimeError("the game is over")
        joint = [0, 0]
        joint[self.human_seat], joint[self.agent_seat] = int(human_action), int(agent_action)
        self.state, reward, shaped, _ = engine.step(self.state, np.array([joint], np.int64))
        observe(self.state, out=self.obs)
        r = float(reward[0])
        self.score += r
        self.shaped += shaped[0]
        log = self.log
        log.actions.append((joint[0], joint[1]))
        log.agent_missed.append(bool(agent_missed))
        log.agent_lag.append(int(agent_lag))
        log.human_ms.append(float(human_ms))
        log.rewards.append(r)
        log.states.append(encode_state(self.state))
        return r

    def note_latency(self, ms: float) -> None:
        """The latency of the frame of the step just taken (see `StepLog.latency_ms`)."""
        self.log.latency_ms.append(float(ms))

    def layout_message(self) -> dict:
        """What the page needs once to draw the kitchen: its size and its static tiles."""
        return {
            "name": self.layout.name,
            "width": self.layout.width,
            "height": self.layout.height,
            "tiles": [int(t) for t in self.layout.tiles],
        }

    def frame(self) -> dict:
        """The current state as the page draws it (cells are `CellCode`s; pots carry status)."""
        s = self.state
        return {
            "type": "frame",
            "t": self.t,
            "steps": self.steps,
            "score": self.score,
            "cells": [int(c) for c in s.cells[0]],
            "players": [
                {"pos": int(s.pos[0, p]), "facing": int(s.facing[0, p]), "held": int(s.held[0, p])}
                for p in (0, 1)
            ],
        }


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (0-100) by the nearest-rank method; NaN for no values."""
    if not values:
        return math.nan
    ordered = sorted(values)
    rank = max(1, math.ceil(q / 100 * len(ordered)))
    return ordered[rank - 1]
