import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.overcooked.pettingzoo_env import OvercookedParallelEnv


@pytest.mark.parametrize("name", LAYOUTS)
def test_parallel_api_test_passes(name):
    parallel_api_test(OvercookedParallelEnv(name), num_cycles=450)


@pytest.mark.parametrize("name", ["cramped_room", "counter_circuit"])
def test_parallel_seed_test_passes(name):
    parallel_seed_test(lambda: OvercookedParallelEnv(name))


def test_episode_truncates_after_400_steps():
    env = OvercookedParallelEnv("cramped_room")
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, _, terminations, truncations, _ = env.step({a: 4 for a in env.agents})
        steps += 1
    assert steps == 400 and all(truncations.values()) and not any(terminations.values())


def test_same_seed_gives_same_start_facing():
    a, b = OvercookedParallelEnv(), OvercookedParallelEnv()
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)


def test_ansi_render_draws_the_kitchen():
    env = OvercookedParallelEnv("cramped_room", render_mode="ansi")
    env.reset(seed=0)
    assert env.render().splitlines()[0].split() == ["X", "X", "P0", "X", "X"]
