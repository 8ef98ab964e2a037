"""PPO over the batched engine: self-play (one policy, both seats) for a population of K
independent agents at once, and best response to a pool of frozen partners.

Defaults follow JaxMARL's IPPO-FF for Overcooked: separate 64-64 tanh actor and critic on the
flattened observation, orthogonal init, Adam at 2.5e-4 annealed linearly to 0, gamma 0.99,
GAE lambda 0.95, clip 0.2, entropy 0.01, value 0.5 (clipped value loss), grad-norm 0.5, the
shaped reward annealed from 1 to 0 over the first half of training.

A population of K agents is one batched network (weights stacked on a leading K dimension, run
with batched matrix products), so K agents cost one Python loop, not K. Adam is elementwise, so one
Adam over the stacked weights is K independent Adams; gradient norms are clipped per agent.

Where the time goes (CPU): at 1,024 samples a minibatch, torch's per-operation cost rivals the
arithmetic. The hot paths therefore run in C where a compiler is found (`kernels.c`, built by
`ahtbench.native`): self-play rollouts (the forward pass, sampling and the engine's step, each
thread playing its share of the games), the PPO gradient (forward and backward in one call),
clipping with Adam, a whole update's minibatches in one call, and GAE. Without a compiler the
same computation runs in torch: the backward pass written out by hand
(`PopulationNet._ppo_grads_torch`), all weights and gradients in one flat buffer each, the first
layer as row lookups, and minibatches of several thousand samples split over Python threads. The
tests check both against each other and against autograd.

The whole algorithm reads top to bottom in `_train`; its parts live beside it: the network in
`population_net.py`, the optimiser in `optimizer.py`, best-response partners in
`partner_pool.py`.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from ahtbench import nets
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import cell_codes, observation_shape
from ahtbench.train import kernels
from ahtbench.train.config import PPOConfig, config_dict
from ahtbench.train.optimizer import FlatAdam
from ahtbench.train.partner_pool import PartnerPool, partner_actions
from ahtbench.train.population_net import Minibatch, PopulationNet

# Samples below which a minibatch's part is not worth a thread of its own (measured): the
# kernels hand work to their threads in microseconds; torch's many small operations need the
# GIL between them (1.3x for two parts of 1,024 samples, slower for two of 512).
MIN_PART_C = 256
MIN_PART_TORCH = 1024


class Snapshot(NamedTuple):
    """Every member's weights after `update` updates (0: the initial policy), with each one's
    mean self-play return over the episodes it last finished (NaN before the first)."""

    update: int
    env_steps: int
    returns: list[float]
    weights: list[dict]


@dataclass(frozen=True)
class TrainResult:
    net: PopulationNet
    env_steps: int
    seconds: float
    curve: list[dict]
    snapshots: list[Snapshot] = dataclasses.field(default_factory=list)

    @property
    def env_steps_per_s(self) -> float:
        return self.env_steps / self.seconds


def train(
    config: PPOConfig,
    members: int = 1,
    gammas: Sequence[float] | None = None,
    seeds: Sequence[int] | None = None,
    partners: PartnerPool | None = None,
    on_update: Callable[[dict], None] | None = None,
    resume_file: str | Path | None = None,
    save_every_s: float = 60.0,
    snapshots: int = 0,
) -> TrainResult:
    """Train `members` agents by self-play, or one agent as best response to `partners`.

    Args:
        config: hyperparameters; `config.games` games per agent.
        members: K, agents trained side by side (self-play only).
        gammas: (K,) discount per agent (H_gamma); default config.gamma for all.
        seeds: (K,) initialisation seeds; default config.seed + k.
        partners: if given, train one agent as best response: in every game and episode it
            takes a random seat and a partner member drawn at random plays the other (each
            member plays the same number of games), acting with a speed drawn from the pool.
        on_update: called after every update with that update's row of the learning curve.
        resume_file: where to keep the run's whole state (weights, optimizer, random generators,
            games in progress) every `save_every_s` seconds; a run that finds this file resumes
            from it and continues exactly as if never stopped. The file is removed at the end.
        snapshots: N > 0 keeps every member's weights at N + 1 evenly spaced updates, the
            initial policy and the final one included, each with its mean self-play return over
            the episodes last finished (`TrainResult.snapshots`; self-play only).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the update runs one thread per core itself (kernels or pool)
    try:
        # Build the C paths (`ahtbench.native`) now, not in the timed loop.
        cell_codes(engine.step(engine.reset(get_layout(config.layout), 1, 0), [[0, 0]])[0])
        if kernels.library() is not None:
            kernels.set_threads(threads)
        # OpenMP's thread count is per thread: the pool's threads must be told too.
        pool = (
            ThreadPoolExecutor(threads - 1, initializer=torch.set_num_threads, initargs=(1,))
            if threads > 1 and kernels.library() is None
            else None
        )
        with pool or nullcontext():
            return _train(
                config,
                members,
                gammas,
                seeds,
                partners,
                on_update,
                resume_file,
                save_every_s,
                threads,
                pool,
                snapshots,
            )
    finally:
        torch.set_num_threads(threads)


def _train(
    config,
    members,
    gammas,
    seeds,
    partners,
    on_update,
    resume_file,
    save_every_s,
    threads,
    pool,
    snapshots,
) -> TrainResult:
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    layout = get_layout(config.layout)
    policy_config = nets.PolicyConfig(observation_shape(layout), hidden=config.hidden)
    k = members if partners is None else 1
    seeds = list(seeds) if seeds is not None else [config.seed * 1000 + i for i in range(k)]
    gamma = torch.tensor(list(gammas) if gammas is not None else [config.gamma] * k)
    if len(seeds) != k or len(gamma) != k:
        raise ValueError(f"need {k} seeds and gammas, got {len(seeds)} and {len(gamma)}")
    base_codes = engine.rules(layout).initial_cells
    net = PopulationNet(policy_config, seeds, base_codes)
    optimizer = FlatAdam(net)
    shards = [net] + [net.grad_shard() for _ in range(threads - 1)]

    g = config.games
    if partners is not None and g % partners.k:
        raise ValueError(f"games ({g}) must be a multiple of the partners ({partners.k})")
    if snapshots and partners is not None:
        raise ValueError("snapshots are kept of self-play runs only")
    snapshot_at = (
        {round(i * config.updates / snapshots) for i in range(snapshots + 1)}
        if snapshots
        else set()
    )
    kept: list[Snapshot] = []
    member_return = np.full(k, np.nan)  # each member's mean over its last finished episodes
    n_games = k * g  # self-play: agent i plays games [i*g, (i+1)*g) in both seats
    per_agent = 2 * g if partners is None else g  # samples per agent per step
    d = layout.n_cells  # inputs are cell codes, see PopulationNet
    n_actions = net.w_actor.shape[-1]
    t_steps = config.rollout_steps
    obs_buf = torch.zeros((t_steps, k, per_agent, d), dtype=torch.int64)
    act_buf = torch.zeros((t_steps, k, per_agent), dtype=torch.int64)
    logp_buf = torch.zeros((t_steps, k, per_agent))
    val_buf = torch.zeros((t_steps + 1, k, per_agent))
    rew_buf = torch.zeros((t_steps, k, per_agent))
    done_buf = torch.zeros((t_steps, k, per_agent))

    state = engine.reset(layout, n_games, rng)
    obs = cell_codes(state)
    games = np.arange(n_games)
    learner_seat = rng.integers(0, 2, n_games)
    partner_speed = rng.choice(partners.speeds, n_games) if partners is not None else None
    partner_games = rng.permutation(n_games) if partners is not None else None
    if partners is not None:
        partners.reset_agents(n_games, rng)
    episode_return = np.zeros(n_games)
    curve: list[dict] = []
    env_steps = 0
    first_update, elapsed_before = 0, 0.0
    identity = {
        "config": config_dict(config),
        "seeds": seeds,
        "gammas": gamma.tolist(),
        "partners": list(partners.names) if partners is not None else None,
        "state_format": 3,  # what the file holds (2: _Adam's state; 3: snapshots, partners)
        "snapshots": snapshots,
    }
    resume_file = Path(resume_file) if resume_file is not None else None
    if resume_file is not None and resume_file.is_file():
        saved = torch.load(resume_file, weights_only=False)
        if saved["identity"] != identity:
            raise ValueError(f"{resume_file} belongs to a different run; remove it to start over")
        net.load_state_dict(saved["net"])
        optimizer.load_state_dict(saved["optimizer"])
        gen.set_state(saved["gen"])
        torch.set_rng_state(saved["torch_rng"])
        rng.bit_generator.state = saved["rng"]
        state, learner_seat, partner_speed, partner_games = saved["games"]
        obs = cell_codes(state)
        episode_return, curve, env_steps = (
            saved["episode_return"],
            saved["curve"],
            saved["env_steps"],
        )
        first_update, elapsed_before = saved["update"], saved["seconds"]
        kept, member_return = saved["snapshots"], saved["member_return"]
        if partners is not None:
            partners.restore_agents(saved["partner_agents"])
    start = time.perf_counter() - elapsed_before
    last_save = time.perf_counter()

    def learner_view(obs: np.ndarray) -> np.ndarray:
        if partners is None:  # (2, K*g, ...) -> (K, 2g, D): agent i sees both seats of its games
            return obs.reshape(2, k, g, d).transpose(1, 0, 2, 3).reshape(k, 2 * g, d)
        return obs[learner_seat, games].reshape(1, g, d)

    def keep_snapshot(update: int) -> None:
        if update in snapshot_at and not any(s.update == update for s in kept):
            weights = [copy.deepcopy(net.member(i).state_dict()) for i in range(k)]
            kept.append(Snapshot(update, env_steps, member_return.tolist(), weights))

    for update in range(first_update, config.updates):
        keep_snapshot(update)
        progress = update / config.updates
        lr = config.lr * (1.0 - progress)
        shaped_weight = max(0.0, 1.0 - progress / config.shaped_reward_fraction)
        finished: list[float] = []

        # Rollout: t_steps joint steps of every game; in C where it can run (self-play), in
        # segments that end where the episodes do.
        in_c = partners is None and kernels.can_roll_out(layout)
        pre = net.precompute() if kernels.library() is None else None  # the torch code's tables
        # The same draws as net.act's, one step after another, taken at once.
        u = torch.rand((t_steps, k, per_agent, n_actions), generator=gen) if in_c else None
        t = 0
        while t < t_steps:
            if in_c:
                steps = min(t_steps - t, engine.HORIZON - int(state.time[0]))
                part = slice(t, t + steps)
                state, reward, shaped = kernels.rollout(
                    net, state, u[part], obs_buf[part], act_buf[part], logp_buf[part], val_buf[part]
                )
                for r in reward:
                    episode_return += r
                r = reward[:, None, :] + shaped_weight * shaped.transpose(0, 2, 1)  # (steps, 2, Kg)
                rew_buf[part] = torch.from_numpy(
                    r.reshape(steps, 2, k, g).transpose(0, 2, 1, 3).reshape(steps, k, 2 * g)
                )
                ended = bool(state.time[0] >= engine.HORIZON)
                done_buf[part] = 0.0
                done_buf[t + steps - 1] = ended
            else:
                steps = 1
                x = torch.from_numpy(learner_view(obs))
                obs_buf[t] = x
                action, logp, value = net.act(x, gen, pre)
                act_buf[t], logp_buf[t], val_buf[t] = action, logp, value
                a = action.numpy()
                if partners is None:
                    joint = a.reshape(k, 2, g).transpose(1, 0, 2).reshape(2, n_games).T
                else:
                    joint = np.empty((n_games, 2), np.int64)
                    joint[games, learner_seat] = a[0]
                    joint[games, 1 - learner_seat] = partner_actions(
                        partners, obs[1 - learner_seat, games], partner_games, partner_speed, gen
                    )
                state, reward, shaped, done = engine.step(state, joint)
                episode_return += reward
                if partners is None:
                    r = reward[None, :] + shaped_weight * shaped.T  # (2, K*g)
                    rew_buf[t] = torch.from_numpy(
                        r.reshape(2, k, g).transpose(1, 0, 2).reshape(k, 2 * g)
                    )
                else:
                    r = reward + shaped_weight * shaped[games, learner_seat]
                    rew_buf[t] = torch.from_numpy(r[None].astype(np.float32))
                done_buf[t] = bool(done[0])
                ended = bool(done[0])
            t += steps
            if ended:  # every game ends at step 400 together
                finished.extend(episode_return.tolist())
                if partners is None:
                    member_return = episode_return.reshape(k, g).mean(1)
                episode_return[:] = 0
                state = engine.reset(layout, n_games, rng)
                learner_seat = rng.integers(0, 2, n_games)
                if partners is not None:
                    partner_speed = rng.choice(partners.speeds, n_games)
                    partner_games = rng.permutation(n_games)
                    partners.reset_agents(n_games, rng)
            obs = cell_codes(state)
            env_steps += g * steps  # per agent
        with torch.no_grad():
            val_buf[t_steps] = net(torch.from_numpy(learner_view(obs)), pre)[1]

        adv = _gae(rew_buf, done_buf, val_buf, gamma, config.gae_lambda)
        ret = adv + val_buf[:t_steps]

        # PPO update: the same minibatch indices for every agent; losses summed over agents.
        n = t_steps * per_agent
        samples = Minibatch(
            *(
                x.transpose(0, 1).reshape(k, n, *x.shape[3:]).contiguous()
                for x in (obs_buf, act_buf, logp_buf, adv, ret, val_buf[:t_steps])
            )
        )
        if kernels.library() is not None:  # every minibatch in one call, its threads kept
            order = torch.stack([torch.randperm(n, generator=gen) for _ in range(config.epochs)])
            size = -(-n // config.minibatches)  # torch.chunk's
            stats = kernels.ppo_update(
                shards, samples, order, size, MIN_PART_C, config, optimizer, lr
            )
        else:
            stats = torch.zeros(3)
            for _ in range(config.epochs):
                order = torch.randperm(n, generator=gen)
                for idx in order.chunk(config.minibatches):
                    part_stats, used = _minibatch_grads(shards, pool, samples, idx, config)
                    stats += part_stats.mean(1)
                    optimizer.step(lr, config.max_grad_norm, used)
        mean_stats = (stats / (config.epochs * config.minibatches)).tolist()
        row = {
            "update": update + 1,
            "env_steps": env_steps,
            "seconds": round(time.perf_counter() - start, 3),
            "episode_return": float(np.mean(finished)) if finished else float("nan"),
            "episodes": len(finished),
            "shaped_weight": shaped_weight,
            "policy_loss": float(mean_stats[0]),
            "value_loss": float(mean_stats[1]),
            "entropy": float(mean_stats[2]),
        }
        curve.append(row)
        if resume_file is not None and time.perf_counter() - last_save >= save_every_s:
            _atomic_save(
                resume_file,
                {
                    "identity": identity,
                    "update": update + 1,
                    "seconds": time.perf_counter() - start,
                    "net": net.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "gen": gen.get_state(),
                    "torch_rng": torch.get_rng_state(),
                    "rng": rng.bit_generator.state,
                    "games": (state, learner_seat, partner_speed, partner_games),
                    "episode_return": episode_return,
                    "curve": curve,
                    "env_steps": env_steps,
                    "snapshots": kept,
                    "member_return": member_return,
                    "partner_agents": partners.agent_state() if partners is not None else None,
                },
            )
            last_save = time.perf_counter()
        if on_update:
            on_update(row)
    keep_snapshot(config.updates)
    if resume_file is not None:
        resume_file.unlink(missing_ok=True)
    return TrainResult(
        net=net,
        env_steps=env_steps,
        seconds=time.perf_counter() - start,
        curve=curve,
        snapshots=sorted(kept, key=lambda s: s.update) if snapshots else [],
    )


def _minibatch_grads(
    shards: list[PopulationNet],
    pool: ThreadPoolExecutor | None,
    samples: Minibatch,
    index: torch.Tensor,
    config,
) -> tuple[torch.Tensor, list[PopulationNet]]:
    """The gradient of one minibatch, its parts computed side by side on threads (the kernels
    and torch's operations release the GIL): returns `ppo_grads`' (3, K) and the shards used,
    whose gradients sum to the minibatch's. `_train` calls it without the kernels; with them it
    takes `kernels.ppo_update`, which this one minibatch at a time is the tests' reference for."""
    k, n = samples.act.shape[0], len(index)
    if kernels.library() is not None:  # the kernels split the minibatch over threads of their own
        used = shards[: max(1, min(len(shards), k * n // MIN_PART_C))]
        c, c_batch = config, kernels.batch(samples, index.contiguous())
        return kernels.ppo_grads(used, c_batch, c.clip, c.ent_coef, c.vf_coef), used
    shards = shards[: max(1, min(len(shards), k * n // MIN_PART_TORCH))]
    bounds = np.linspace(0, n, len(shards) + 1).astype(int).tolist()
    parts = list(zip(bounds, bounds[1:], strict=False))
    futures = [
        pool.submit(s._ppo_grads_torch, samples, index, config, p)
        for s, p in zip(shards[1:], parts[1:], strict=True)
    ]
    stats = shards[0]._ppo_grads_torch(samples, index, config, parts[0])
    for future in futures:
        stats += future.result()
    return stats, shards


def _gae(reward, done, value, gamma, lam: float) -> torch.Tensor:
    """Generalised advantage estimation, per agent with its own gamma: rewards and dones
    (T, K, P), values (T + 1, K, P), gammas (K) -> advantages (T, K, P)."""
    if kernels.library() is not None:
        return kernels.gae(reward, done, value, gamma, lam)
    adv = torch.zeros(reward.shape)
    last = torch.zeros(reward.shape[1:])
    gam = gamma[:, None]
    for t in reversed(range(len(reward))):
        live = 1.0 - done[t]
        delta = reward[t] + gam * value[t + 1] * live - value[t]
        last = delta + gam * lam * live * last
        adv[t] = last
    return adv


def _atomic_save(path: Path, obj) -> None:
    """Write then rename, so an interruption never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def save_curve(path: str | Path, curve: list[dict]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(curve[0]))
        writer.writeheader()
        writer.writerows(curve)


__all__ = [
    "PPOConfig",
    "PartnerPool",
    "PopulationNet",
    "Snapshot",
    "TrainResult",
    "config_dict",
    "save_curve",
    "train",
]
