"""One Overcooked game as a PettingZoo `ParallelEnv` with gymnasium spaces.

The episode ends after 400 steps with truncation (a time limit); nothing terminates it earlier.
`infos[agent]["shaped_reward"]` carries the shaped reward of that player's last step.
"""

from __future__ import annotations

import numpy as np
from pettingzoo import ParallelEnv

from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import Layout, get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.overcooked.render import render_text
from ahtbench.overcooked.spaces import action_space, observation_space


class OvercookedParallelEnv(ParallelEnv):
    metadata = {"name": "ahtbench_overcooked_v0", "render_modes": ["ansi", "human"]}

    def __init__(
        self, layout: Layout | str = "cramped_room", render_mode: str | None = None
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        self.layout = get_layout(layout)
        self.render_mode = render_mode
        self.possible_agents = ["player_0", "player_1"]
        self.agents: list[str] = []
        self._state: engine.State | None = None
        self._rng = np.random.default_rng()
        self._observation_space = observation_space(self.layout)
        self._action_space = action_space()

    def observation_space(self, agent: str):
        return self._observation_space

    def action_space(self, agent: str):
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._state = engine.reset(self.layout, 1, self._rng)
        self.agents = list(self.possible_agents)
        return self._observations(), {agent: {} for agent in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() first")
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise ValueError(f"no action for {', '.join(missing)}")
        joint = np.array([[int(actions[agent]) for agent in self.possible_agents]])
        self._state, reward, shaped, done = engine.step(self._state, joint)
        obs = self._observations()
        rewards = {agent: float(reward[0]) for agent in self.agents}
        over = bool(done[0])
        terminations = {agent: False for agent in self.agents}
        truncations = {agent: over for agent in self.agents}
        infos = {
            agent: {"shaped_reward": float(shaped[0, i])} for i, agent in enumerate(self.agents)
        }
        if over:
            self.agents = []
        if self.render_mode == "human":
            print(self.render())
        return obs, rewards, terminations, truncations, infos

    def _observations(self) -> dict:
        both = observe(self._state)
        return {agent: both[i, 0] for i, agent in enumerate(self.possible_agents)}

    def render(self) -> str | None:
        if self.render_mode is None or self._state is None:
            return None
        return render_text(self._state, 0)

    def close(self) -> None:
        pass
