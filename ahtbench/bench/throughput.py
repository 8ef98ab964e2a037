"""Throughput measurements: our engine (and JaxMARL's on the same machine for comparison), the
PPO trainer, and a full evaluation of the bundled MLP policy."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import ALIASES, Layout
from ahtbench.overcooked.observe import observe

WARMUP_STEPS = 20


def bench_env(layout: Layout, batch: int, steps: int, seed: int = 0) -> dict:
    """Step B games with uniformly random joint actions, observing both seats every step.

    One env step = one joint transition of one game, so the rate is B * steps / seconds.
    """
    rng = np.random.default_rng(seed)
    state = engine.reset(layout, batch, seed)
    obs = observe(state)
    for _ in range(WARMUP_STEPS):
        state, *_ = engine.step(state, rng.integers(0, 6, size=(batch, 2)))
        observe(state, out=obs)
    state = engine.reset(layout, batch, seed)
    start = time.perf_counter()
    for _ in range(steps):
        state, _, _, done = engine.step(state, rng.integers(0, 6, size=(batch, 2)))
        if done[0]:
            state = engine.reset(layout, batch, rng)
        observe(state, out=obs)
    seconds = time.perf_counter() - start
    how = engine.implementation()  # engine.c, or the numpy code where it cannot be built
    name = "ahtbench (C)" if how == "c" else "ahtbench (numpy)"
    return _figures(name, layout, batch, steps, seconds) | {"implementation": how}


def _figures(engine_name: str, layout: Layout, batch: int, steps: int, seconds: float) -> dict:
    return {
        "env_steps_per_s": batch * steps / seconds,
        "batch": batch,
        "layout": layout.name,
        "steps": steps,
        "seconds": seconds,
        "engine": engine_name,
    }


def jaxmarl_layout_name(layout: Layout) -> str:
    from jaxmarl.environments.overcooked import overcooked_layouts

    if layout.name in overcooked_layouts:
        return layout.name
    for alias, name in ALIASES.items():
        if name == layout.name and alias in overcooked_layouts:
            return alias
    raise ValueError(f"JaxMARL has no layout {layout.name!r}")


def bench_jaxmarl_env(
    layout: Layout, batch: int, steps: int, seed: int = 0, auto_reset: bool = True
) -> dict:
    """JaxMARL 0.2.0's jit(vmap(step)) inside lax.scan with random actions (needs the parity extra).

    Observations are folded into a checksum carried through the scan, so XLA cannot skip
    computing them; compilation is excluded from the timing. `auto_reset=True` times the public
    `step` (which also computes a reset state every step, as JaxMARL's auto-reset does);
    False times `step_env`, the transition alone.
    """
    try:
        import jax
        import jax.numpy as jnp
        from jaxmarl.environments.overcooked import Overcooked, overcooked_layouts
    except ImportError as err:
        from ahtbench.errors import UserError

        raise UserError(
            f"JaxMARL is not installed ({err.name}): pip install -e '.[parity]'"
        ) from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = Overcooked(layout=overcooked_layouts[jaxmarl_layout_name(layout)])

    def run(key):
        _, state = jax.vmap(env.reset)(jax.random.split(key, batch))

        def body(carry, _):
            state, key, checksum = carry
            key, k_act, k_step = jax.random.split(key, 3)
            a = jax.random.randint(k_act, (batch, 2), 0, 6)
            obs, state, _, _, _ = jax.vmap(env.step if auto_reset else env.step_env)(
                jax.random.split(k_step, batch), state, {"agent_0": a[:, 0], "agent_1": a[:, 1]}
            )
            checksum += obs["agent_0"].sum(dtype=jnp.uint32) + obs["agent_1"].sum(dtype=jnp.uint32)
            return (state, key, checksum), None

        (_, _, checksum), _ = jax.lax.scan(body, (state, key, jnp.uint32(0)), None, length=steps)
        return checksum

    run = jax.jit(run)
    run(jax.random.PRNGKey(seed + 1)).block_until_ready()  # compile
    start = time.perf_counter()
    run(jax.random.PRNGKey(seed)).block_until_ready()
    variant = "step" if auto_reset else "step_env"
    return _figures(
        f"jaxmarl {_version('jaxmarl')} {variant}",
        layout,
        batch,
        steps,
        time.perf_counter() - start,
    )


def _version(package: str) -> str:
    from importlib.metadata import version

    return version(package)


BUNDLED_MLP = Path(__file__).resolve().parents[2] / "agents" / "examples" / "torch_policy_agent.py"


def bench_evaluate(
    db: Path,
    episodes: int | None = None,
    workers: int | None = None,
    path: Path = BUNDLED_MLP,
    registry: str | None = None,
    references=None,
    isolation: str = "auto",
    bundled: Path | None = None,
) -> dict:
    """Evaluate the bundled MLP policy on all five layouts, twice, into the results file `db`.

    The first evaluation is a fresh user's: `db` should not exist yet, so the reference runs are
    copied from the bundled results file (`bundled`, default leaderboard/results.sqlite), or
    computed where it lacks them. The second, under
    another name so that none of its runs is stored yet, is the everyday case: a full
    evaluation with the references stored.

    Returns:
        Figures of both evaluations: wall seconds, env steps (one joint transition of one game)
        per second, and where the evaluator's time went (seconds summed over worker processes).
    """
    from ahtbench.evaluate import EvalConfig, evaluate, shipped
    from ahtbench.evaluate.config import DEFAULT_EPISODES

    options = {"registry": registry} if registry else {}
    kwargs = {"references": references} if references is not None else {}

    figures = {}
    for label in ("first", "stored"):
        config = EvalConfig(
            path=str(path),
            episodes=episodes or DEFAULT_EPISODES,
            workers=workers,
            db=str(db),
            name=f"bench-{label}",
            isolation=isolation,
            **options,
        )
        start = time.perf_counter()
        shipped_from = shipped.BUNDLED_RESULTS
        if bundled is not None:
            shipped.BUNDLED_RESULTS = Path(bundled)
        try:
            ev = evaluate(config, **kwargs)
        finally:
            shipped.BUNDLED_RESULTS = shipped_from
        wall = time.perf_counter() - start
        env_steps = 2 * len(ev.pairs) * config.episodes * engine.HORIZON
        split = vars(ev.split)
        figures[label] = {
            "wall_s": wall,
            "env_steps": env_steps,
            "env_steps_per_s": env_steps / wall,
            "pairs": len(ev.pairs),
            "workers": ev.workers,
            "split_s": dict(split),
            # the rest: starting workers and the submission's processes, loading, summarizing
            "other_s": max(ev.workers * wall - sum(split.values()), 0.0),
        }
    figures["episodes"] = episodes or DEFAULT_EPISODES
    figures["isolation"] = ev.config.isolation
    figures["layouts"] = list(ev.layouts)
    figures["submission"] = str(path)
    figures["engine"] = engine.implementation()
    return figures


def bench_train(config, members: int, changes: dict[str, float]) -> dict:
    """Train `members` self-play PPO agents with `config` (a `train.ppo.PPOConfig`; `changes`
    are the fields it changed from the defaults), then play each agent with itself, as
    train-reference checks its self-play thresholds (agent k has seed ``config.seed + k``, the
    population's seeds for seed 0).

    Returns:
        Figures: env steps (all members) per second, wall seconds, the last mean return, each
        seed's self-play return, the run's shape, and which code ran (C kernels or numpy/torch).
    """
    import math
    import os
    import platform

    from ahtbench.nets import PolicyAgent
    from ahtbench.train import kernels
    from ahtbench.train.population import SELF_PLAY_EVAL_GAMES, self_play_return
    from ahtbench.train.ppo import train

    result = train(config, members=members)
    returns = [r["episode_return"] for r in result.curve if not math.isnan(r["episode_return"])]
    env_steps = result.env_steps * members
    self_play = [
        self_play_return(config.layout, PolicyAgent(result.net.member(k))) for k in range(members)
    ]
    return {
        "env_steps_per_s": env_steps / result.seconds,
        "env_steps": env_steps,
        "members": members,
        "seconds": result.seconds,
        "final_return": returns[-1] if returns else None,
        "self_play_returns": dict(
            zip(range(config.seed, config.seed + members), self_play, strict=True)
        ),
        "self_play_games": SELF_PLAY_EVAL_GAMES,
        "layout": config.layout,
        "games": config.games,
        "rollout_steps": config.rollout_steps,
        "minibatches": config.minibatches,
        "shaped_reward_fraction": config.shaped_reward_fraction,
        "changes": changes,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        # which code ran: the C fast paths, or the numpy and torch code they replace
        "kernels": kernels.status(),
        "engine": engine.implementation(),
    }
