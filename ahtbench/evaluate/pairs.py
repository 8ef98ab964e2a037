"""One pair (a partner on a layout, both seats): its seeds and how it is played."""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import HORIZON
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.rollout import validate_actions
from ahtbench.store import RunKey, RunResult, now


@dataclass(frozen=True)
class Pair:
    """One partner on one layout, both seats: the unit of work (two runs in the store)."""

    partner_id: str
    category: str
    layout: str
    episodes: int
    seed: int

    def runs(self) -> tuple[RunKey, RunKey]:
        return tuple(
            RunKey(self.partner_id, self.category, self.layout, seat, self.seed, self.episodes)
            for seat in (0, 1)
        )


def _hash_seed(*parts: object) -> int:
    digest = hashlib.sha256("/".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:7], "little")


def game_seed(base_seed: int, layout: str) -> int:
    """The recorded seed of every pair on `layout`: a stable 56-bit hash of (seed, layout).

    It fixes the games' initial states and the submission's reset seed. It is the same for every
    partner, so that nothing the submission is given (seeds, first observations) tells it which
    partner it plays with, and all partners are played from the same initial states.
    """
    return _hash_seed(int(base_seed), layout)


def partner_seed(seed: int, partner_id: str) -> int:
    """The partner's reset seed in a pair with game seed `seed` (never shown to the submission)."""
    return _hash_seed(int(seed), partner_id)


@dataclass(frozen=True)
class PairOutcome:
    """Results of one pair; arrays are (2, N): row s holds the games with the agent in seat s.

    Attributes:
        returns: sparse team returns.
        shaped: the agent's shaped returns.
        partner_shaped: the partner's shaped returns.
        started: ISO time the pair started.
        wall_s: seconds it took.
        agent_s: seconds spent inside the agent's calls (sandboxed agents only, else 0).
    """

    returns: np.ndarray
    shaped: np.ndarray
    partner_shaped: np.ndarray
    started: str
    wall_s: float
    agent_s: float

    def run_results(self) -> tuple[RunResult, RunResult]:
        return tuple(
            RunResult(
                self.returns[s],
                self.shaped[s],
                self.partner_shaped[s],
                self.started,
                self.wall_s / 2,
                self.agent_s / 2,
            )
            for s in (0, 1)
        )


def play_pair(
    agent, partner, layout: str, n_games: int, seed: int, partner_seed: int
) -> PairOutcome:
    """Play 2 * n_games games: the agent in seat 0 in the first half, in seat 1 in the second.

    The game seed `seed` fixes the initial states; the agent is reset with a seed derived from
    it, the partner with `partner_seed`. An agent with `send_act`/`receive_act` (a sandboxed one)
    computes while the partner does.
    """
    started, t0 = now(), time.perf_counter()
    n, b = n_games, 2 * n_games
    state = engine.reset(get_layout(layout), b, seed)
    agent_seed = int(np.random.SeedSequence(seed).generate_state(1)[0])
    sandbox = getattr(agent, "sandbox", None)
    agent_s0 = sandbox.time_used if sandbox else 0.0
    agent.reset(b, agent_seed)
    partner.reset(b, partner_seed)
    obs = observe(state)
    mine, theirs = np.empty_like(obs[0]), np.empty_like(obs[0])
    joint = np.empty((b, 2), np.int64)
    returns, shaped = np.zeros(b), np.zeros((b, 2))
    overlap = hasattr(agent, "send_act")
    for _ in range(HORIZON):
        if overlap:
            agent.send_act(obs[0, :n], obs[1, n:])
        else:
            mine[:n], mine[n:] = obs[0, :n], obs[1, n:]
        theirs[:n], theirs[n:] = obs[1, :n], obs[0, n:]
        p = validate_actions(partner.act(theirs), b, "partner")
        a = agent.receive_act() if overlap else validate_actions(agent.act(mine), b, "agent")
        joint[:n, 0], joint[n:, 1] = a[:n], a[n:]
        joint[:n, 1], joint[n:, 0] = p[:n], p[n:]
        state, reward, step_shaped, _ = engine.step(state, joint)
        returns += reward
        shaped += step_shaped
        observe(state, out=obs)
    agent_shaped = np.stack([shaped[:n, 0], shaped[n:, 1]])
    partner_shaped = np.stack([shaped[:n, 1], shaped[n:, 0]])
    return PairOutcome(
        returns=returns.reshape(2, n),
        shaped=agent_shaped,
        partner_shaped=partner_shaped,
        started=started,
        wall_s=time.perf_counter() - t0,
        agent_s=(sandbox.time_used - agent_s0) if sandbox else 0.0,
    )
