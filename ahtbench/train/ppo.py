"""PPO over the batched engine: self-play (one policy, both seats) for a population of K
independent agents at once, and best response to a pool of frozen partners.

Defaults follow JaxMARL's IPPO-FF for Overcooked: separate 64-64 tanh actor and critic on the
flattened observation, orthogonal init, Adam at 2.5e-4 annealed linearly to 0, gamma 0.99,
GAE lambda 0.95, clip 0.2, entropy 0.01, value 0.5 (clipped value loss), grad-norm 0.5, the
shaped reward annealed from 1 to 0 over the first half of training.

A population of K agents is one batched network (weights stacked on a leading K dimension, run
with batched matrix products), so K agents cost one Python loop, not K. Adam is elementwise, so one
Adam over the stacked weights is K independent Adams; gradient norms are clipped per agent.

The whole algorithm reads top to bottom in `train`; the rest are its parts.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ahtbench import nets
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import Action
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import cell_codes, encoding_table, observation_shape

URGENCY = 25  # the urgency channel of the observation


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


class PopulationNet(nn.Module):
    """K independent IPPO-FF actor-critics, evaluated as one batched network.

    Member k starts with exactly the weights of `nets.ActorCritic(config, seed=seeds[k])` and
    `member(k)` returns it as such a network again, so checkpoints use the common format.

    The networks take cell codes (`observe.cell_codes`) instead of the flattened observation and
    compute exactly the same function, much faster. An observation is the encoding table looked
    up at each cell's code, so the first layer W x is a sum over cells of one row per (cell, code)
    of the matrix E = table @ W. Most cells keep their starting code most of the time (empty
    floor, empty counter, dispensers), so W x = sum_c E[c, base_c] + sum over the few changed
    cells of (E[c, code] - E[c, base_c]), plus the urgency channel's weights when it is on: a
    handful of row lookups per sample instead of H*W*26 mostly-zero multiply-adds, and gradients
    still reach W. Actor and critic share these lookups (their first layers stand side by side in
    one matrix) and run their deeper layers as one batched product, with separate weights.

    Args:
        config: network shape.
        seeds: one initialisation seed per member.
        base_codes: (H*W,) the usual code of each cell (the layout's starting codes); any choice
            gives the same outputs, a good one makes them cheaper.
    """

    def __init__(
        self, config: nets.PolicyConfig, seeds: Sequence[int], base_codes: np.ndarray | None = None
    ) -> None:
        super().__init__()
        self._init_from([nets.ActorCritic(config, seed=int(s)) for s in seeds], base_codes)

    @classmethod
    def from_members(
        cls, members: Sequence[nets.ActorCritic], base_codes: np.ndarray | None = None
    ) -> PopulationNet:
        pop = cls.__new__(cls)
        nn.Module.__init__(pop)
        pop._init_from(members, base_codes)
        return pop

    def _init_from(self, members: Sequence[nets.ActorCritic], base_codes) -> None:
        self.config = members[0].config
        self.k = len(members)
        self.n_cells = self.config.obs_shape[0] * self.config.obs_shape[1]
        layers = [
            (
                [lin for lin in m.actor if isinstance(lin, nn.Linear)],
                [lin for lin in m.critic if isinstance(lin, nn.Linear)],
            )
            for m in members
        ]
        n = len(layers[0][0])

        def weight(i, side):  # (K, in, out)
            return torch.stack([ls[side][i].weight.detach().T for ls in layers])

        def bias(i, side):  # (K, 1, out)
            return torch.stack([ls[side][i].bias.detach()[None] for ls in layers])

        self.w_in = nn.Parameter(torch.cat([weight(0, 0), weight(0, 1)], -1))  # (K, D, 2h)
        self.b_in = nn.Parameter(torch.cat([bias(0, 0), bias(0, 1)], -1))
        # Hidden layers: actor members then critic members, (2K, h, h).
        self.w_hidden = nn.ParameterList(
            [nn.Parameter(torch.cat([weight(i, 0), weight(i, 1)])) for i in range(1, n - 1)]
        )
        self.b_hidden = nn.ParameterList(
            [nn.Parameter(torch.cat([bias(i, 0), bias(i, 1)])) for i in range(1, n - 1)]
        )
        self.w_actor, self.b_actor = nn.Parameter(weight(n - 1, 0)), nn.Parameter(bias(n - 1, 0))
        self.w_critic, self.b_critic = nn.Parameter(weight(n - 1, 1)), nn.Parameter(bias(n - 1, 1))
        table = encoding_table().astype(np.float32)
        self.n_plain = len(table) // 2  # codes >= n_plain are the same cells with urgency on
        assert (table[self.n_plain :, :URGENCY] == table[: self.n_plain, :URGENCY]).all()
        self.register_buffer("table", torch.from_numpy(table[: self.n_plain]), persistent=False)
        if base_codes is None:
            base_codes = np.zeros(self.n_cells, np.int64)
        self.register_buffer(
            "base", torch.as_tensor(np.asarray(base_codes, np.int64)), persistent=False
        )

    def precompute(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The first layer's lookup rows (K*HW*codes, 2h), base sum (K, 1, 2h) and urgency
        weights (K, 1, 2h). Depends on the weights only: compute once per rollout."""
        k = self.k
        w = self.w_in.reshape(k * self.n_cells, -1, self.w_in.shape[-1])  # (K*HW, 26, 2h)
        rows = torch.matmul(self.table, w).reshape(k, self.n_cells, self.n_plain, -1)
        base_rows = rows[:, torch.arange(self.n_cells), self.base]  # (K, HW, 2h)
        delta = (rows - base_rows[:, :, None]).reshape(-1, rows.shape[-1])
        urgency = w.reshape(k, self.n_cells, -1, w.shape[-1])[:, :, URGENCY].sum(1, keepdim=True)
        return delta, base_rows.sum(1, keepdim=True) + self.b_in, urgency

    def _hidden(self, codes: torch.Tensor, pre=None) -> torch.Tensor:
        """(K, N, HW) codes -> (2K, N, h) last hidden activations (actor members first)."""
        k, n, hw = codes.shape
        delta, base_sum, urgency = self.precompute() if pre is None else pre
        urgent = codes[:, :, :1] >= self.n_plain  # (K, N, 1): urgency is on in every cell or none
        plain = codes - urgent * self.n_plain
        ki, ni, ci = torch.nonzero(plain != self.base, as_tuple=True)
        rows = delta.index_select(0, (ki * hw + ci) * self.n_plain + plain[ki, ni, ci])
        x = torch.zeros(k * n, delta.shape[-1]).index_add(0, ki * n + ni, rows).reshape(k, n, -1)
        x = torch.tanh(x + base_sum + urgent * urgency)  # (K, N, 2h)
        x = torch.cat(x.chunk(2, dim=-1))  # (2K, N, h)
        for w_h, b_h in zip(self.w_hidden, self.b_hidden, strict=True):
            x = torch.tanh(torch.baddbmm(b_h, x, w_h))
        return x

    def forward(self, codes: torch.Tensor, pre=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(K, N, H*W) int64 cell codes -> ((K, N, 6) logits, (K, N) values).

        `pre` is `precompute()`'s result, to reuse while the weights do not change."""
        x = self._hidden(codes, pre)
        logits = torch.baddbmm(self.b_actor, x[: self.k], self.w_actor)
        value = torch.baddbmm(self.b_critic, x[self.k :], self.w_critic)
        return logits, value.squeeze(-1)

    def logits(self, codes: torch.Tensor, pre=None) -> torch.Tensor:
        return self.forward(codes, pre)[0]

    def grad_sq_norms(self) -> torch.Tensor:
        """(K,) squared gradient norm of each member."""
        total = torch.zeros(self.k)
        for p in self.parameters():
            if p.grad is not None:
                total += (
                    p.grad.pow(2)
                    .reshape(-1, self.k, *p.shape[1:])
                    .transpose(0, 1)
                    .reshape(self.k, -1)
                    .sum(1)
                )
        return total

    def scale_grads(self, scale: torch.Tensor) -> None:
        for p in self.parameters():
            if p.grad is not None:
                g = p.grad.view(-1, self.k, *p.shape[1:])
                g.mul_(scale.reshape(1, self.k, *([1] * (p.dim() - 1))))

    def member(self, k: int) -> nets.ActorCritic:
        """Member k as a standalone `nets.ActorCritic` (a copy)."""
        out = nets.ActorCritic(self.config)
        actor = [lin for lin in out.actor if isinstance(lin, nn.Linear)]
        critic = [lin for lin in out.critic if isinstance(lin, nn.Linear)]
        h = self.w_in.shape[-1] // 2
        with torch.no_grad():
            for side, linears in ((0, actor), (1, critic)):
                linears[0].weight.copy_(self.w_in[k, :, side * h : (side + 1) * h].T)
                linears[0].bias.copy_(self.b_in[k, 0, side * h : (side + 1) * h])
                for i, (w_h, b_h) in enumerate(zip(self.w_hidden, self.b_hidden, strict=True)):
                    linears[i + 1].weight.copy_(w_h[side * self.k + k].T)
                    linears[i + 1].bias.copy_(b_h[side * self.k + k, 0])
            actor[-1].weight.copy_(self.w_actor[k].T)
            actor[-1].bias.copy_(self.b_actor[k, 0])
            critic[-1].weight.copy_(self.w_critic[k].T)
            critic[-1].bias.copy_(self.b_critic[k, 0])
        return out.eval()


class PartnerPool:
    """Frozen partners for best-response training, each game played with one of them.

    Args:
        members: the partners' networks (M).
        layout: the layout they play.
        speeds: (S,) probabilities of acting (else STAY), one drawn per game and episode; [1.0]
            for plain partners, e.g. [0, 0.25, 0.5, 0.75, 1] for the speed prior H_speed.
        names: one label per member, for manifests.
    """

    def __init__(
        self,
        members: Sequence[nets.ActorCritic],
        layout,
        speeds: Sequence[float] = (1.0,),
        names: Sequence[str] = (),
    ) -> None:
        layout = get_layout(layout)
        self.net = PopulationNet.from_members(members, engine.rules(layout).initial_cells).eval()
        with torch.no_grad():
            self.pre = self.net.precompute()
        self.speeds = np.asarray(speeds, np.float64)
        self.names = tuple(names)

    @classmethod
    def from_checkpoints(cls, paths: Sequence[str | Path], speeds: Sequence[float] = (1.0,)):
        loaded = [nets.load_policy(p) for p in paths]
        layouts = {manifest.layout for _, manifest in loaded}
        if len(layouts) != 1:
            raise ValueError(f"partners must share one layout; got {sorted(layouts)}")
        return cls([m for m, _ in loaded], layouts.pop(), speeds, [str(p) for p in paths])


@dataclass(frozen=True)
class TrainResult:
    net: PopulationNet
    env_steps: int
    seconds: float
    curve: list[dict]

    @property
    def env_steps_per_s(self) -> float:
        return self.env_steps / self.seconds


def _sample(logits: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Categorical samples by the Gumbel-max trick (one random draw, no normalisation)."""
    u = torch.rand(logits.shape, generator=gen).clamp_(1e-12, 1.0)
    return (logits - torch.log(-torch.log(u))).argmax(-1)


def train(
    config: PPOConfig,
    members: int = 1,
    gammas: Sequence[float] | None = None,
    seeds: Sequence[int] | None = None,
    partners: PartnerPool | None = None,
    on_update: Callable[[dict], None] | None = None,
    resume_file: str | Path | None = None,
    save_every_s: float = 60.0,
) -> TrainResult:
    """Train `members` agents by self-play, or one agent as best response to `partners`.

    Args:
        config: hyperparameters; `config.games` games per agent.
        members: K, agents trained side by side (self-play only).
        gammas: (K,) discount per agent (H_gamma); default config.gamma for all.
        seeds: (K,) initialisation seeds; default config.seed + k.
        partners: if given, train one agent as best response: in every game it takes a random
            seat and a partner member plays the other, acting with a speed drawn from the pool.
        on_update: called after every update with that update's row of the learning curve.
        resume_file: where to keep the run's whole state (weights, optimizer, random generators,
            games in progress) every `save_every_s` seconds; a run that finds this file resumes
            from it and continues exactly as if never stopped. The file is removed at the end.
    """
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
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr, eps=1e-5)

    g = config.games
    if partners is not None and g % partners.net.k:
        raise ValueError(f"games ({g}) must be a multiple of the partners ({partners.net.k})")
    n_games = k * g  # self-play: agent i plays games [i*g, (i+1)*g) in both seats
    per_agent = 2 * g if partners is None else g  # samples per agent per step
    d = layout.n_cells  # inputs are cell codes, see PopulationNet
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
    episode_return = np.zeros(n_games)
    curve: list[dict] = []
    env_steps = 0
    first_update, elapsed_before = 0, 0.0
    identity = {
        "config": config_dict(config),
        "seeds": seeds,
        "gammas": gamma.tolist(),
        "partners": list(partners.names) if partners is not None else None,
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
        state, learner_seat, partner_speed = saved["games"]
        obs = cell_codes(state)
        episode_return, curve, env_steps = (
            saved["episode_return"],
            saved["curve"],
            saved["env_steps"],
        )
        first_update, elapsed_before = saved["update"], saved["seconds"]
    start = time.perf_counter() - elapsed_before
    last_save = time.perf_counter()

    def learner_view(obs: np.ndarray) -> np.ndarray:
        if partners is None:  # (2, K*g, ...) -> (K, 2g, D): agent i sees both seats of its games
            return obs.reshape(2, k, g, d).transpose(1, 0, 2, 3).reshape(k, 2 * g, d)
        return obs[learner_seat, games].reshape(1, g, d)

    for update in range(first_update, config.updates):
        progress = update / config.updates
        for group in optimizer.param_groups:
            group["lr"] = config.lr * (1.0 - progress)
        shaped_weight = max(0.0, 1.0 - progress / config.shaped_reward_fraction)
        finished: list[float] = []

        # Rollout: t_steps joint steps of every game.
        with torch.no_grad():
            pre = net.precompute()
        for t in range(t_steps):
            x = torch.from_numpy(learner_view(obs))
            obs_buf[t] = x
            with torch.no_grad():
                logits, value = net(x, pre)
                action = _sample(logits, gen)
                logp = torch.log_softmax(logits, -1).gather(-1, action[..., None])[..., 0]
            act_buf[t], logp_buf[t], val_buf[t] = action, logp, value
            a = action.numpy()
            if partners is None:
                joint = a.reshape(k, 2, g).transpose(1, 0, 2).reshape(2, n_games).T
            else:
                joint = np.empty((n_games, 2), np.int64)
                joint[games, learner_seat] = a[0]
                joint[games, 1 - learner_seat] = _partner_actions(
                    partners, obs[1 - learner_seat, games], partner_speed, gen
                )
            state, reward, shaped, done = engine.step(state, joint)
            episode_return += reward
            if partners is None:
                r = reward[None, :] + shaped_weight * shaped.T  # (2, K*g)
                rew_buf[t] = torch.from_numpy(
                    r.reshape(2, k, g).transpose(1, 0, 2).reshape(k, 2 * g)
                )
                done_buf[t] = bool(done[0])
            else:
                r = reward + shaped_weight * shaped[games, learner_seat]
                rew_buf[t] = torch.from_numpy(r[None].astype(np.float32))
                done_buf[t] = bool(done[0])
            if done[0]:  # every game ends at step 400 together
                finished.extend(episode_return.tolist())
                episode_return[:] = 0
                state = engine.reset(layout, n_games, rng)
                learner_seat = rng.integers(0, 2, n_games)
                if partners is not None:
                    partner_speed = rng.choice(partners.speeds, n_games)
            obs = cell_codes(state)
            env_steps += g  # per agent
        with torch.no_grad():
            val_buf[t_steps] = net(torch.from_numpy(learner_view(obs)), pre)[1]

        # Generalised advantage estimation, per agent with its own gamma.
        adv = torch.zeros((t_steps, k, per_agent))
        last = torch.zeros((k, per_agent))
        gam = gamma[:, None]
        for t in reversed(range(t_steps)):
            live = 1.0 - done_buf[t]
            delta = rew_buf[t] + gam * val_buf[t + 1] * live - val_buf[t]
            last = delta + gam * config.gae_lambda * live * last
            adv[t] = last
        ret = adv + val_buf[:t_steps]

        # PPO update: the same minibatch indices for every agent; losses summed over agents.
        n = t_steps * per_agent
        b_obs, b_act, b_logp, b_adv, b_ret, b_val = (
            x.transpose(0, 1).reshape(k, n, *x.shape[3:])
            for x in (obs_buf, act_buf, logp_buf, adv, ret, val_buf[:t_steps])
        )
        stats = []
        for _ in range(config.epochs):
            order = torch.randperm(n, generator=gen)
            for idx in order.chunk(config.minibatches):
                logits, value = net(b_obs[:, idx])
                logp_all = torch.log_softmax(logits, -1)
                logp = logp_all.gather(-1, b_act[:, idx, None])[..., 0]
                ratio = torch.exp(logp - b_logp[:, idx])
                a = b_adv[:, idx]
                a = (a - a.mean(1, keepdim=True)) / (a.std(1, keepdim=True) + 1e-8)
                policy_loss = -torch.min(
                    ratio * a, ratio.clamp(1 - config.clip, 1 + config.clip) * a
                ).mean(1)
                v_old = b_val[:, idx]
                v_clipped = v_old + (value - v_old).clamp(-config.clip, config.clip)
                value_loss = 0.5 * torch.max(
                    (value - b_ret[:, idx]) ** 2, (v_clipped - b_ret[:, idx]) ** 2
                ).mean(1)
                entropy = -(logp_all.exp() * logp_all).sum(-1).mean(1)
                loss = (policy_loss + config.vf_coef * value_loss - config.ent_coef * entropy).sum()
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                _clip_per_member(net, config.max_grad_norm)
                optimizer.step()
                stats.append(
                    (policy_loss.mean().item(), value_loss.mean().item(), entropy.mean().item())
                )

        mean_stats = np.mean(stats, axis=0)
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
                    "games": (state, learner_seat, partner_speed),
                    "episode_return": episode_return,
                    "curve": curve,
                    "env_steps": env_steps,
                },
            )
            last_save = time.perf_counter()
        if on_update:
            on_update(row)
    if resume_file is not None:
        resume_file.unlink(missing_ok=True)
    return TrainResult(
        net=net, env_steps=env_steps, seconds=time.perf_counter() - start, curve=curve
    )


def _atomic_save(path: Path, obj) -> None:
    """Write then rename, so an interruption never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def _partner_actions(
    pool: PartnerPool, obs: np.ndarray, speed: np.ndarray, gen: torch.Generator
) -> np.ndarray:
    """Actions of the partner in every game: game i is played by member i * M // G."""
    m = pool.net.k
    x = torch.from_numpy(np.ascontiguousarray(obs).reshape(m, len(obs) // m, -1))
    with torch.no_grad():
        a = _sample(pool.net.logits(x, pool.pre), gen).reshape(-1).numpy()
    acts = torch.rand(len(obs), generator=gen).numpy() < speed
    return np.where(acts, a, Action.STAY)


def _clip_per_member(net: PopulationNet, max_norm: float) -> None:
    """Scale each agent's gradient so that its global norm is at most max_norm."""
    norm = net.grad_sq_norms().sqrt()
    net.scale_grads((max_norm / (norm + 1e-6)).clamp(max=1.0))


def save_curve(path: str | Path, curve: list[dict]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(curve[0]))
        writer.writeheader()
        writer.writerows(curve)


def config_dict(config: PPOConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(config)))


__all__ = [
    "PPOConfig",
    "PartnerPool",
    "PopulationNet",
    "TrainResult",
    "config_dict",
    "save_curve",
    "train",
]
