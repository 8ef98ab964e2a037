"""PPO's hyperparameters (`PPOConfig`), read by the trainer and by the network's hand-written
gradient, and their plain-dict form for manifests."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of one training run (the CLI maps its options onto these fields)."""

    layout: str = "cramped_room"
    """kitchen to train in"""
    env_steps: int = 3_000_000
    """environment steps per agent (one step = one joint transition of one game)"""
    games: int = 64
    """games per agent played in parallel"""
    rollout_steps: int = 128
    """steps per game between updates"""
    epochs: int = 4
    """passes over each rollout"""
    minibatches: int = 16
    """minibatches per pass (16 gives JaxMARL's minibatch of 1024 samples at the default size)"""
    lr: float = 2.5e-4
    """Adam learning rate, annealed linearly to 0"""
    gamma: float = 0.99
    """discount factor (a population may override it per agent)"""
    gae_lambda: float = 0.95
    clip: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    shaped_reward_fraction: float = 0.5
    """fraction of training over which the shaped-reward weight falls from 1 to 0"""
    hidden: tuple[int, ...] = (64, 64)
    seed: int = 0

    @property
    def updates(self) -> int:
        return max(1, self.env_steps // (self.games * self.rollout_steps))


def config_dict(config: PPOConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(config)))
