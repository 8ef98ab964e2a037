import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.vector_env import VectorOvercooked


def test_step_returns_batched_observations_and_rewards():
    env = VectorOvercooked("counter_circuit", n_games=6, seed=0)
    obs = env.reset()
    assert obs.shape == (2, 6, 5, 8, 26) and obs.dtype == np.uint8
    obs, reward, shaped, done = env.step(np.zeros((6, 2), np.int64))
    assert reward.shape == (6,) and shaped.shape == (6, 2) and done.shape == (6,)


def test_episodes_restart_together_after_400_steps():
    env = VectorOvercooked("cramped_room", n_games=3, seed=0)
    env.reset()
    for t in range(engine.HORIZON):
        _, _, _, done = env.step(np.full((3, 2), 4))
        assert done.all() == (t == engine.HORIZON - 1)
    assert (env.state.time == 0).all()


def test_same_seed_gives_the_same_episodes():
    a, b = VectorOvercooked("cramped_room", 8, seed=5), VectorOvercooked("cramped_room", 8, seed=5)
    assert np.array_equal(a.reset(), b.reset())
