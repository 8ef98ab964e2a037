"""Side-by-side stepping of ahtbench's engine and JaxMARL 0.2.0 (the `parity` extra)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import Layout
from ahtbench.overcooked.observe import observe
from tests.driver import greedy_actions
from tests.jaxmarl_bridge import from_jax, make_env


def run_parity(layout: Layout, n_games: int, seed: int, random_reset: bool = False) -> Counter:
    """Play n_games episodes of 400 steps in both engines from identical states with identical
    joint actions; raise AssertionError at the first difference. Returns event counts."""
    import jax

    env = make_env(layout, random_reset)
    keys = jax.random.split(jax.random.PRNGKey(seed), n_games)
    obs_j, state_j = jax.vmap(env.reset)(keys)
    ours = from_jax(layout, state_j)
    _assert_obs_equal(observe(ours), obs_j, "reset", 0)
    step_j = jax.jit(jax.vmap(env.step_env))
    rng = np.random.default_rng(seed)
    noise = rng.choice([0.05, 0.2, 0.5, 1.0], size=n_games)  # 1.0 = uniformly random play
    events = Counter()
    for t in range(engine.HORIZON):
        actions = greedy_actions(ours, rng, noise)
        keys = jax.random.split(jax.random.PRNGKey(seed * 100_003 + t), n_games)
        obs_j, state_j, rew_j, done_j, info_j = step_j(
            keys, state_j, {"agent_0": actions[:, 0], "agent_1": actions[:, 1]}
        )
        ours, reward, shaped, done = engine.step(ours, actions)
        where = f"{layout.name} step {t + 1}"
        np.testing.assert_array_equal(reward, np.asarray(rew_j["agent_0"]), err_msg=where)
        np.testing.assert_array_equal(
            shaped[:, 0], np.asarray(info_j["shaped_reward"]["agent_0"]), err_msg=where
        )
        np.testing.assert_array_equal(
            shaped[:, 1], np.asarray(info_j["shaped_reward"]["agent_1"]), err_msg=where
        )
        np.testing.assert_array_equal(done, np.asarray(done_j["__all__"]), err_msg=where)
        _assert_obs_equal(observe(ours), obs_j, where, t + 1)
        theirs = from_jax(layout, state_j)
        for field in ("pos", "facing", "held", "cells", "time"):
            np.testing.assert_array_equal(
                getattr(ours, field), getattr(theirs, field), err_msg=f"{where} {field}"
            )
        events["deliveries"] += int((reward > 0).sum())
        for value, name in ((3, "onion_or_plate"), (5, "soup_pickup")):
            events[name] += int((shaped == value).sum())
        events["plate_bonus"] += int(((shaped == 3) & (ours.held == engine.Item.PLATE)).sum())
        events["onion_in_pot"] += int(((shaped == 3) & (ours.held == engine.Item.NOTHING)).sum())
    events["steps"] = n_games * engine.HORIZON
    return events


def _assert_obs_equal(ours: np.ndarray, obs_j: dict, where: str, t: int) -> None:
    for seat in (0, 1):
        theirs = np.asarray(obs_j[f"agent_{seat}"])
        assert ours[seat].shape == theirs.shape, (where, ours[seat].shape, theirs.shape)
        if not np.array_equal(ours[seat], theirs):
            g, y, x, c = np.argwhere(ours[seat] != theirs)[0]
            raise AssertionError(
                f"{where}: seat {seat} obs differs at game {g} y {y} x {x} channel {c}: "
                f"ours {ours[seat][g, y, x, c]} jaxmarl {theirs[g, y, x, c]}"
            )
