"""Human biases as wrappers around any `Agent`, and the biased variants of the scripted chef.

The wrappers apply to any agent (scripted, behaviour-cloned, PPO) and compose:

* `slowed(agent, p)`: acts with probability p, else stays (the speed prior: a slower player);
* `delayed(agent, k)`: acts on the observation from k steps earlier (reaction latency);
* `noisy(agent, epsilon)`: with probability epsilon a uniformly random action instead.

The chef variants change what the scripted chef plans (`ahtbench.scripted.ChefConfig`):

* `myopic(layout, horizon)`: sees only sub-tasks within `horizon` steps, no anticipation;
* `preferring(layout, preference)`: only one sub-task family (HSP's scripted policies).

`chef(layout, ...)` builds any combination from plain parameters; it is the factory the partner
registry names (`ahtbench.biases:chef`), so a partner's bias parameters are its keyword arguments.
"""

from __future__ import annotations

import numpy as np

from ahtbench.agent import Agent, reads_codes
from ahtbench.overcooked.engine import N_ACTIONS, Action
from ahtbench.overcooked.layouts import Layout
from ahtbench.scripted import ChefConfig, Preference, ScriptedChef

_STAY = int(Action.STAY)


def _seeds(seed: int) -> tuple[int, int]:
    """Two independent seeds from one: the wrapper's own and the wrapped agent's."""
    own, inner = np.random.SeedSequence(seed).generate_state(2)
    return int(own), int(inner)


class _Wrapper:
    """A bias around `self.agent`: it reads cell codes (`act_codes`) where the agent does."""

    agent: Agent

    @property
    def reads_codes(self) -> bool:
        return reads_codes(self.agent)


class Slowed(_Wrapper):
    """Acts with probability p in each game and step, else stays (the wrapped agent still sees
    every observation, so its own bookkeeping stays in step with the game)."""

    def __init__(self, agent: Agent, p: float) -> None:
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"slowed: p is a probability in [0, 1], got {p}")
        self.agent, self.p = agent, float(p)
        self._rng = np.random.default_rng(0)

    def reset(self, n_games: int, seed: int) -> None:
        own, inner = _seeds(seed)
        self._rng = np.random.default_rng(own)
        self.agent.reset(n_games, inner)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._slow(self.agent.act(obs))

    def act_codes(self, codes: np.ndarray) -> np.ndarray:
        return self._slow(self.agent.act_codes(codes))

    def _slow(self, action) -> np.ndarray:
        action = np.asarray(action)
        moves = self._rng.random(action.shape[0]) < self.p
        return np.where(moves, action, _STAY)


class Delayed(_Wrapper):
    """Acts on the observation from k steps earlier (reaction latency); stays for the first k
    steps of an episode, before anything has been perceived."""

    def __init__(self, agent: Agent, k: int) -> None:
        if int(k) != k or k < 0:
            raise ValueError(f"delayed: k is a whole number of steps >= 0, got {k}")
        self.agent, self.k = agent, int(k)
        self._buffer: np.ndarray | None = None
        self._t = 0

    def reset(self, n_games: int, seed: int) -> None:
        self.agent.reset(n_games, seed)
        self._buffer, self._t = None, 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._delay(obs, self.agent.act)

    def act_codes(self, codes: np.ndarray) -> np.ndarray:
        return self._delay(codes, self.agent.act_codes)

    def _delay(self, seen: np.ndarray, act) -> np.ndarray:
        """act on what was seen k steps ago (observations or codes, whichever comes)."""
        if self.k == 0:
            return act(seen)
        if self._buffer is None or self._buffer.shape[1:] != seen.shape:
            self._buffer = np.empty((self.k, *seen.shape), seen.dtype)
        slot = self._t % self.k  # holds what was seen at step t - k, once t >= k
        if self._t >= self.k:
            action = np.asarray(act(self._buffer[slot]))
        else:
            action = np.full(seen.shape[0], _STAY, np.int64)
        # Copy: the engine reuses the buffer it passed us.
        np.copyto(self._buffer[slot], seen)
        self._t += 1
        return action


class Noisy(_Wrapper):
    """With probability epsilon in each game and step, a uniformly random action instead."""

    def __init__(self, agent: Agent, epsilon: float) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"noisy: epsilon is a probability in [0, 1], got {epsilon}")
        self.agent, self.epsilon = agent, float(epsilon)
        self._rng = np.random.default_rng(0)

    def reset(self, n_games: int, seed: int) -> None:
        own, inner = _seeds(seed)
        self._rng = np.random.default_rng(own)
        self.agent.reset(n_games, inner)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._noise(self.agent.act(obs))

    def act_codes(self, codes: np.ndarray) -> np.ndarray:
        return self._noise(self.agent.act_codes(codes))

    def _noise(self, action) -> np.ndarray:
        action = np.asarray(action)
        n = action.shape[0]
        random = self._rng.integers(0, N_ACTIONS, size=n)
        return np.where(self._rng.random(n) < self.epsilon, random, action)


def slowed(agent: Agent, p: float) -> Slowed:
    """`agent` acting with probability p per step, staying otherwise."""
    return Slowed(agent, p)


def delayed(agent: Agent, k: int) -> Delayed:
    """`agent` acting on the observation from k steps earlier."""
    return Delayed(agent, k)


def noisy(agent: Agent, epsilon: float) -> Noisy:
    """`agent` taking a uniformly random action with probability epsilon per step."""
    return Noisy(agent, epsilon)


def myopic(layout: str | Layout, horizon: int) -> ScriptedChef:
    """A chef that only sees sub-tasks within `horizon` steps and does not anticipate its
    partner; with nothing in sight it wanders."""
    return ScriptedChef(layout, ChefConfig(horizon=horizon, anticipate=False))


def preferring(layout: str | Layout, preference: Preference | str) -> ScriptedChef:
    """A chef that takes on only one family of sub-tasks (`Preference`)."""
    return ScriptedChef(layout, ChefConfig(preference=Preference(preference)))


def chef(
    layout: str | Layout,
    *,
    preference: Preference | str = Preference.ALL,
    horizon: int | None = None,
    epsilon: float = 0.0,
    delay: int = 0,
    p_act: float = 1.0,
) -> Agent:
    """A scripted chef with any combination of biases; the partner registry's factory.

    Args:
        layout: the kitchen.
        preference: the sub-tasks it takes on.
        horizon: myopia (see `myopic`); None sees the whole kitchen.
        epsilon: probability of a random action per step (`noisy`).
        delay: reaction latency in steps (`delayed`); the chef knows it and does not press
            twice before its first press can show (`ChefConfig.latency`).
        p_act: probability of acting per step (`slowed`).

    Returns:
        The chef, wrapped innermost-first in noisy, delayed, slowed where those are set.
    """
    config = ChefConfig(
        preference=Preference(preference),
        horizon=horizon,
        anticipate=horizon is None,
        latency=delay,
    )
    agent: Agent = ScriptedChef(layout, config)
    if epsilon:
        agent = noisy(agent, epsilon)
    if delay:
        agent = delayed(agent, delay)
    if p_act != 1.0:
        agent = slowed(agent, p_act)
    return agent
