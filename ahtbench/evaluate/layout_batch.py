"""One layout's batch: every pair of a layout played together, one submission call per step.

The submission answers one `act` call per step for the games of all partners and both seats of
a layout: 2 * K * N games for K partners and N episodes per seat. Games [0, K * N) put it in seat
0, games [K * N, 2 * K * N) in seat 1; within each half the partners' games are shuffled by a
permutation derived from the game seed, so the batch has no fixed block per partner (it is told
no partner identity; as before, one who reads this code can rebuild the order). Each partner
still plays only its own 2 * N games, in the order and with the seeds of `play_pair`, and every
partner's games start from the states `play_pair` starts from. Because the engine steps each
game on its own, a pair's games are then exactly those of `play_pair` whenever the submission's
action in a game depends only on that game (a deterministic policy); a submission that draws
from one random stream over its whole batch sees the same kind of games but other draws (and
they depend on which pairs of the layout are played together), which is why the layout batch
came with ahtbench 0.2.0: results are stored per ahtbench version, so pair-by-pair results of
0.1.0 are never resumed or mixed with these.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ahtbench.agent import reads_codes
from ahtbench.evaluate.pairs import PairOutcome
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import HORIZON
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import cell_codes, expand_rows, observation_shape
from ahtbench.rollout import validate_actions
from ahtbench.store import now


@dataclass
class TimeSplit:
    """Seconds the evaluator spent on each part of its work (summed over layouts).

    Attributes:
        submission: waiting for the submission's reset and act answers (beyond the partners'
            work it overlaps with) and handing it observations.
        partners: inside the partners' reset and act calls.
        engine: stepping the games and computing both seats' observations.
        store: writing the finished runs to the results file.
    """

    submission: float = 0.0
    partners: float = 0.0
    engine: float = 0.0
    store: float = 0.0

    def add(self, other: TimeSplit) -> None:
        for name in vars(self):
            setattr(self, name, getattr(self, name) + getattr(other, name))


@dataclass(frozen=True)
class LayoutOutcome:
    """Results of one layout's batch: one `PairOutcome` per partner, in the order given."""

    pairs: tuple[PairOutcome, ...]
    split: TimeSplit = field(default_factory=TimeSplit)


def game_slots(seed: int, n_partners: int, n_games: int) -> np.ndarray:
    """(K, 2, N) int64: the batch index of partner k's game e with the submission in seat s.

    Seat-0 games fill [0, K * N) and seat-1 games [K * N, 2 * K * N); within each half, one
    permutation drawn from the game seed mixes the partners' games.
    """
    half = n_partners * n_games
    order = np.random.default_rng(np.random.SeedSequence([int(seed), half])).permutation(half)
    slots = order.reshape(n_partners, 1, n_games) + np.array([0, half]).reshape(1, 2, 1)
    return np.ascontiguousarray(slots, np.int64)


def play_layout(
    agent,
    partners: Sequence,
    layout: str,
    n_games: int,
    seed: int,
    partner_seeds: Sequence[int],
) -> LayoutOutcome:
    """Play every partner with the agent on `layout`: 2 * n_games games each, in one batch.

    Args:
        agent: the submission (an `Agent`; one with `send_act`/`receive_act`, a sandboxed one,
            computes while the partners do).
        partners: K partner `Agent`s, each playing only its own games.
        layout: the layout name.
        n_games: N, episodes per partner and seat.
        seed: the game seed: it fixes the initial states (the same for every partner, as in
            `play_pair`) and the agent's reset seed.
        partner_seeds: each partner's reset seed.

    Returns:
        The `LayoutOutcome`, pair k's arrays laid out as `play_pair`'s.
    """
    started, t0 = now(), time.perf_counter()
    split = TimeSplit()
    k, n = len(partners), n_games
    slots = game_slots(seed, k, n)  # (K, 2, N)
    b = 2 * k * n
    half = k * n
    # Every partner's games start from play_pair's states: game (s, e) of a pair is game
    # s * N + e of one reset of 2N games.
    grid = get_layout(layout)
    pair_state = engine.reset(grid, 2 * n, seed)
    source = np.empty(b, np.int64)
    source[slots.reshape(-1)] = np.tile(np.arange(2 * n), k)
    state = pair_state[source]
    agent_seed = int(np.random.SeedSequence(seed).generate_state(1)[0])
    sandbox = getattr(agent, "sandbox", None)
    agent_s0 = sandbox.time_used if sandbox else 0.0

    t = time.perf_counter()
    agent.reset(b, agent_seed)
    t1 = time.perf_counter()
    for partner, p_seed in zip(partners, partner_seeds, strict=True):
        partner.reset(2 * n, p_seed)
    t2 = time.perf_counter()
    split.submission += t1 - t
    split.partners += t2 - t1
    # Observations are one table lookup per cell code (`observe`); each is made once, where it
    # is read: the agent's straight into the batch its sandbox reads (no copy), and a partner's
    # batch (its seat-1 games, the agent in seat 0, then its seat-0 games) into its own buffer,
    # as when played alone (one that keeps a reference to its observations never sees
    # another partner's). A partner that acts from cell codes (`reads_codes`) gets its batch's
    # codes instead, and no observation is made for it.
    n_cells = grid.n_cells
    direct = hasattr(agent, "obs_buffer")
    overlap = hasattr(agent, "send_act")
    mine = agent.obs_buffer() if direct else np.empty((b, *observation_shape(grid)), np.uint8)
    # rows of the (2 * B, H * W) codes of both seats that the agent reads (seat 0 in games
    # [0, K * N), seat 1 after) and that partner j reads, in its batch order
    agent_rows = np.concatenate([np.arange(half), b + np.arange(half, b)])
    partner_rows = np.concatenate([b + slots[:, 0], slots[:, 1]], axis=1)
    coded = [j for j, partner in enumerate(partners) if reads_codes(partner)]
    seeing = [j for j in range(k) if j not in coded]
    coded_rows, seeing_rows = partner_rows[coded], partner_rows[seeing]
    their_codes = np.empty((len(coded), 2 * n, n_cells), np.int64)
    theirs = np.empty((len(seeing), 2 * n, *mine.shape[1:]), np.uint8)
    plays = [None] * k
    for i, j in enumerate(coded):
        plays[j] = (partners[j].act_codes, their_codes[i])
    for i, j in enumerate(seeing):
        plays[j] = (partners[j].act, theirs[i])
    # partner j's answers land in the joint actions of its games: the agent's seat-0 games
    # (the partner in seat 1), then its seat-1 games (the partner in seat 0)
    partner_targets = np.concatenate([2 * slots[:, 0] + 1, 2 * slots[:, 1]], axis=1)
    partner_actions = np.empty((k, 2 * n), np.int64)
    joint = np.empty((b, 2), np.int64)
    flat_joint = joint.reshape(-1)
    returns, shaped = np.zeros(b), np.zeros((b, 2))
    codes = cell_codes(state)
    split.engine += time.perf_counter() - t2
    for _ in range(HORIZON):
        t = time.perf_counter()
        both_seats = codes.reshape(2 * b, n_cells)
        expand_rows(both_seats, agent_rows, mine)
        if direct:
            agent.send_act()
        elif overlap:
            agent.send_act(mine)
        t1 = time.perf_counter()
        if seeing:
            expand_rows(both_seats, seeing_rows, theirs)
        if coded:
            np.take(both_seats, coded_rows, axis=0, out=their_codes, mode="clip")
        for j, (act, seen) in enumerate(plays):
            partner_actions[j] = validate_actions(act(seen), 2 * n, "partner")
        flat_joint[partner_targets] = partner_actions
        t2 = time.perf_counter()
        a = agent.receive_act() if overlap else validate_actions(agent.act(mine), b, "agent")
        joint[:half, 0], joint[half:, 1] = a[:half], a[half:]
        t3 = time.perf_counter()
        state, reward, step_shaped, _ = engine.step(state, joint)
        returns += reward
        shaped += step_shaped
        codes = cell_codes(state)
        split.submission += (t1 - t) + (t3 - t2)
        split.partners += t2 - t1
        split.engine += time.perf_counter() - t3
    wall_s = time.perf_counter() - t0
    agent_s = (sandbox.time_used - agent_s0) if sandbox else 0.0
    seat = np.array([0, 1]).reshape(2, 1)
    outcomes = []
    for j in range(k):
        games = slots[j]
        outcomes.append(
            PairOutcome(
                returns=returns[games],
                shaped=shaped[games, seat],
                partner_shaped=shaped[games, 1 - seat],
                started=started,
                wall_s=wall_s / k,
                agent_s=agent_s / k,
            )
        )
    return LayoutOutcome(tuple(outcomes), split)
