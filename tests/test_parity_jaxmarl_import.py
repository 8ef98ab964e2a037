"""`ahtbench import jaxmarl` against JaxMARL and flax themselves (the `parity` extra).

An IPPO-FF `ActorCritic`, written with flax.linen as JaxMARL's baselines/IPPO/ippo_ff_overcooked.py
defines it (jaxmarl 0.2.0 on PyPI ships the library without its baselines), is built and trained
a little with jax on observations of JaxMARL's own Overcooked, saved with
``flax.serialization.to_bytes`` and imported; ahtbench's logits must equal jax's to 1e-5 on
1,000 observations from all five layouts.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("jaxmarl", reason="needs the parity extra: pip install -e '.[parity]'")
pytest.importorskip("flax", reason="needs the parity extra: pip install -e '.[parity]'")
pytestmark = pytest.mark.parity

import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from flax import serialization  # noqa: E402
from flax.linen.initializers import constant, orthogonal  # noqa: E402

from ahtbench.cli import main  # noqa: E402
from ahtbench.nets import load_policy  # noqa: E402
from ahtbench.overcooked.layouts import LAYOUTS  # noqa: E402
from tests.fixtures.jaxmarl_params import FIXTURE_LAYOUT, flax_msgpack, params_tree  # noqa: E402
from tests.jaxmarl_bridge import JAX_NAMES, make_env  # noqa: E402

OBS_PER_LAYOUT = 200  # x 5 layouts = 1,000
TRAIN_STEPS = 25


class ActorCritic(nn.Module):
    """JaxMARL's IPPO-FF network; returns the actor's logits where JaxMARL wraps them in
    distrax.Categorical (not a dependency of jaxmarl 0.2.0)."""

    action_dim: int
    activation: str = "tanh"

    @nn.compact
    def __call__(self, x):
        activation = nn.relu if self.activation == "relu" else nn.tanh
        actor_mean = nn.Dense(64, kernel_init=orthogonal(np.sqrt(2)), bias_init=constant(0.0))(x)
        actor_mean = activation(actor_mean)
        actor_mean = nn.Dense(64, kernel_init=orthogonal(np.sqrt(2)), bias_init=constant(0.0))(
            actor_mean
        )
        actor_mean = activation(actor_mean)
        actor_mean = nn.Dense(
            self.action_dim, kernel_init=orthogonal(0.01), bias_init=constant(0.0)
        )(actor_mean)
        critic = nn.Dense(64, kernel_init=orthogonal(np.sqrt(2)), bias_init=constant(0.0))(x)
        critic = activation(critic)
        critic = nn.Dense(64, kernel_init=orthogonal(np.sqrt(2)), bias_init=constant(0.0))(critic)
        critic = activation(critic)
        critic = nn.Dense(1, kernel_init=orthogonal(1.0), bias_init=constant(0.0))(critic)
        return actor_mean, jnp.squeeze(critic, axis=-1)


def jaxmarl_observations(layout: str, n: int, seed: int) -> np.ndarray:
    """(n, H, W, 26) observations of both seats from JaxMARL's env under random play."""
    env = make_env(LAYOUTS[layout])
    games = 20
    key = jax.random.PRNGKey(seed)
    obs, state = jax.vmap(env.reset)(jax.random.split(key, games))
    step = jax.jit(jax.vmap(env.step_env))
    seen = []
    while sum(len(o) for o in seen) < n:
        seen += [np.asarray(obs["agent_0"]), np.asarray(obs["agent_1"])]
        key, k_act, k_step = jax.random.split(key, 3)
        actions = jax.random.randint(k_act, (2, games), 0, 6)
        obs, state, *_ = step(
            jax.random.split(k_step, games), state, {"agent_0": actions[0], "agent_1": actions[1]}
        )
    return np.concatenate(seen)[:n]


def train_a_little(network: ActorCritic, flat_obs: jnp.ndarray, seed: int):
    """Init as JaxMARL does, then a few gradient steps towards random actions, so that the
    logits are far from the tiny ones of the 0.01-gain initialisation."""
    key_init, key_target = jax.random.split(jax.random.PRNGKey(seed))
    params = network.init(key_init, jnp.zeros(flat_obs.shape[1]))
    targets = jax.random.randint(key_target, (len(flat_obs),), 0, 6)

    def loss(p):
        logits, value = network.apply(p, flat_obs)
        log_probs = jax.nn.log_softmax(logits)
        return (
            -jnp.take_along_axis(log_probs, targets[:, None], 1).mean() + 0.01 * (value**2).mean()
        )

    grad = jax.jit(jax.grad(loss))
    for _ in range(TRAIN_STEPS):
        params = jax.tree_util.tree_map(lambda w, g: w - 1.0 * g, params, grad(params))
    return params


@pytest.fixture(scope="module")
def observations():
    return {
        layout: jaxmarl_observations(layout, OBS_PER_LAYOUT, seed=i)
        for i, layout in enumerate(LAYOUTS)
    }


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_imported_logits_equal_jax_on_all_five_layouts(tmp_path, observations, activation):
    worst, total = 0.0, 0
    for i, layout in enumerate(LAYOUTS):
        obs = observations[layout]
        flat = jnp.asarray(obs.reshape(len(obs), -1), jnp.float32)
        network = ActorCritic(6, activation=activation)
        params = train_a_little(network, flat, seed=i)
        theirs = np.asarray(network.apply(params, flat)[0])
        # the initialisation's logits are about 0.01
        assert np.abs(theirs).max() > 0.2, "training left the logits near zero"
        path = tmp_path / f"{layout}.msgpack"
        path.write_bytes(serialization.to_bytes(params))
        out = tmp_path / f"{layout}.pt"
        args = ["import", "jaxmarl", str(path), "--layout", JAX_NAMES[layout], "--out", str(out)]
        assert main([*args, "--activation", activation]) == 0
        model, manifest = load_policy(out)
        assert manifest.config.hidden == (64, 64)
        with torch.no_grad():
            ours = model.logits(obs).numpy()
        np.testing.assert_allclose(ours, theirs, atol=1e-5, rtol=0, err_msg=layout)
        worst = max(worst, float(np.abs(ours - theirs).max()))
        total += len(obs)
    assert total == 5 * OBS_PER_LAYOUT
    print(f"{activation}: max |ours - jax| over {total} observations: {worst:.2e}")


def test_checked_in_fixture_encoding_is_flax_to_bytes():
    tree = params_tree(FIXTURE_LAYOUT)
    assert flax_msgpack(tree) == serialization.to_bytes(tree)
