"""Frozen partners for best-response training (`PartnerPool`) and their actions each step."""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ahtbench import nets
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import Action
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import encoding_table, observation_shape
from ahtbench.rollout import validate_actions
from ahtbench.train.population_net import PopulationNet


class PartnerPool:
    """Frozen partners for best-response training, each game played with one of them.

    Args:
        members: the partners (M): networks of our trainers (`nets.ActorCritic`, or a
            `nets.PolicyAgent` around one), run batched in one `PopulationNet`, or any other
            agent (`ahtbench.Agent`: reset(n_games, seed), act(obs)), e.g. a behaviour-cloned
            human, which plays its games from their observations as it does when evaluated.
        layout: the layout they play.
        speeds: (S,) probabilities of acting (else STAY), one drawn per game and episode; [1.0]
            for plain partners, e.g. [0, 0.25, 0.5, 0.75, 1] for the speed prior H_speed.
        names: one label per member, for manifests.
    """

    def __init__(
        self,
        members: Sequence,
        layout,
        speeds: Sequence[float] = (1.0,),
        names: Sequence[str] = (),
    ) -> None:
        layout = get_layout(layout)
        self.layout = layout
        self.k = len(members)
        nets_of = [m.model if isinstance(m, nets.PolicyAgent) else m for m in members]
        self.policy_index = [j for j, m in enumerate(nets_of) if isinstance(m, nets.ActorCritic)]
        self.agent_index = [j for j in range(self.k) if j not in self.policy_index]
        self.agents = [members[j] for j in self.agent_index]
        self.net = None
        if self.policy_index:
            policies = [nets_of[j] for j in self.policy_index]
            base = engine.rules(layout).initial_cells
            self.net = PopulationNet.from_members(policies, base).eval()
            with torch.no_grad():
                self.pre = self.net.precompute()
        self.speeds = np.asarray(speeds, np.float64)
        self.names = tuple(names) or tuple(f"member {j}" for j in range(self.k))

    @classmethod
    def from_checkpoints(cls, paths: Sequence[str | Path], speeds: Sequence[float] = (1.0,)):
        loaded = [nets.load_policy(p) for p in paths]
        layouts = {manifest.layout for _, manifest in loaded}
        if len(layouts) != 1:
            raise ValueError(f"partners must share one layout; got {sorted(layouts)}")
        return cls([m for m, _ in loaded], layouts.pop(), speeds, [str(p) for p in paths])

    def reset_agents(self, n_games: int, rng: np.random.Generator) -> None:
        """A new episode for the agent members, each over the games it plays (seeds from `rng`;
        nothing is drawn when every member is a network, so such runs are unchanged)."""
        for agent in self.agents:
            agent.reset(n_games // self.k, int(rng.integers(2**31)))

    def agent_state(self) -> bytes | None:
        """The agent members as they are now (their random generators and histories), for a
        run's resume state."""
        return pickle.dumps(self.agents) if self.agents else None

    def restore_agents(self, state: bytes | None) -> None:
        if state is not None:
            self.agents = pickle.loads(state)


def partner_actions(
    pool: PartnerPool,
    codes: np.ndarray,
    partner_games: np.ndarray,
    speed: np.ndarray,
    gen: torch.Generator,
) -> np.ndarray:
    """Actions of the partner in every game, from the partner seat's (G, H*W) cell codes.

    `partner_games` is a permutation of the G games, drawn anew every episode: member j of the
    M partners plays games partner_games[j * G/M : (j + 1) * G/M], so each game's partner is
    drawn at random from the pool and each member plays the same number of games (one batch).
    """
    m, per = pool.k, len(codes) // pool.k
    games_of = partner_games.reshape(m, per)
    a = np.empty(len(codes), np.int64)
    if pool.net is not None:
        played = games_of[pool.policy_index].reshape(-1)
        x = torch.from_numpy(np.ascontiguousarray(codes[played]).reshape(pool.net.k, per, -1))
        with torch.no_grad():
            a[played] = pool.net.act(x, gen, pool.pre)[0].reshape(-1).numpy()
    if pool.agents:
        shape = (per, *observation_shape(pool.layout))
        for j, agent in zip(pool.agent_index, pool.agents, strict=True):
            obs = encoding_table()[codes[games_of[j]]].reshape(shape)
            a[games_of[j]] = validate_actions(agent.act(obs), per, f"partner {pool.names[j]}")
    acts = torch.rand(len(codes), generator=gen).numpy() < speed
    return np.where(acts, a, Action.STAY)
