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
`ahtbench.native`): the forward pass, sampling, the PPO gradient (forward and backward in one
call, a minibatch split over the kernels' own threads), clipping with Adam, and GAE; the engine
and the observation codes have C paths of their own. Without a compiler the same computation runs
in torch: the backward pass written out by hand (`PopulationNet._ppo_grads_torch`), all weights
and gradients in one flat buffer each, the first layer as row lookups, and minibatches of several
thousand samples split over Python threads. The tests check both against each other and against
autograd.

The whole algorithm reads top to bottom in `_train`; the rest are its parts.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import pickle
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ahtbench import nets
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import Action
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import cell_codes, encoding_table, observation_shape
from ahtbench.rollout import validate_actions
from ahtbench.train import kernels

URGENCY = 25  # the urgency channel of the observation
# Samples below which a minibatch's part is not worth a thread of its own (measured): the
# kernels hand work to their threads in microseconds; torch's many small operations need the
# GIL between them (1.3x for two parts of 1,024 samples, slower for two of 512).
MIN_PART_C = 256
MIN_PART_TORCH = 1024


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


class Minibatch(NamedTuple):
    """N samples per member: (K, N, H*W) cell codes, and (K, N) actions, their log-probabilities
    when played, advantages, returns and value estimates."""

    codes: torch.Tensor
    act: torch.Tensor
    logp: torch.Tensor
    adv: torch.Tensor
    ret: torch.Tensor
    val: torch.Tensor


class _Tables(NamedTuple):
    """What the forward pass reads that depends on the weights only (`precompute`)."""

    rows: torch.Tensor
    """(K*HW*codes, 2h) the first layer's output for each (member, cell, code)"""
    delta: torch.Tensor
    """(K*HW*codes, 2h) the same less the row of the cell's base code"""
    base_sum: torch.Tensor
    """(K, 2h) the base codes' rows summed, plus the bias"""
    b_in: torch.Tensor
    """(K, 2h) the first layer's bias"""
    urgency: torch.Tensor
    """(K, 2h) the urgency channel's weights summed over cells"""
    w_head: torch.Tensor
    b_head: torch.Tensor
    """the output layers (`_heads`)"""


class _ChangedCells(NamedTuple):
    """The cells whose code differs from their base code, as embedding-bag lookups."""

    urgent: torch.Tensor
    """(K, N, 1) 1.0 where the urgency layer is on"""
    rows: torch.Tensor
    """(M,) row of `precompute`'s delta table for each changed cell"""
    sample: torch.Tensor
    """(M,) ascending k * N + n: the sample each changed cell belongs to"""
    offsets: torch.Tensor
    """(K * N,) where each sample's lookups start"""


def _tanh_(x: torch.Tensor) -> torch.Tensor:
    """tanh in place, as 2 / (1 + exp(-2x)) - 1: about twice as fast as torch.tanh on CPU."""
    return x.mul_(-2.0).exp_().add_(1.0).reciprocal_().mul_(2.0).sub_(1.0)


def _tanh_backward(g: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """g * (1 - y^2), the gradient through y = tanh(x), in one pass (autograd's own kernel)."""
    return torch.ops.aten.tanh_backward(g, y)


def _log_softmax(logits: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """log_softmax (torch's kernel is slow for 6 actions)."""
    shifted = logits - logits.amax(dim, keepdim=True)
    return shifted.sub_(shifted.exp().sum(dim, keepdim=True).log_())


def _group_order(keys: torch.Tensor) -> torch.Tensor:
    """An order that groups equal nonnegative keys (numpy's radix sort on 16-bit digits)."""
    k = keys.numpy()
    if k.size == 0 or k.max() < 1 << 16:
        return torch.from_numpy(np.argsort(k.astype(np.uint16), kind="stable"))
    low = np.argsort((k & 0xFFFF).astype(np.uint16), kind="stable")
    high = np.argsort((k[low] >> 16).astype(np.uint16), kind="stable")
    return torch.from_numpy(low[high])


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
        self.urgency_channel = URGENCY
        assert (table[self.n_plain :, :URGENCY] == table[: self.n_plain, :URGENCY]).all()
        self.register_buffer("table", torch.from_numpy(table[: self.n_plain]), persistent=False)
        if base_codes is None:
            base_codes = np.zeros(self.n_cells, np.int64)
        self.register_buffer(
            "base", torch.as_tensor(np.asarray(base_codes, np.int64)), persistent=False
        )
        self._cells = torch.arange(self.n_cells)
        self._row_offsets = torch.arange(self.k * self.n_cells).view(self.k, 1, -1) * self.n_plain
        # All weights, and all gradients, live in one flat buffer each (the parameters are views
        # into them), so that Adam and gradient clipping are a few whole-buffer operations.
        flat = torch.cat([p.detach().reshape(-1) for p in self.parameters()])
        self._bind(flat, torch.zeros_like(flat))

    def _bind(self, flat: torch.Tensor, flat_grad: torch.Tensor) -> None:
        self.flat, self.flat_grad = flat, flat_grad
        offset = 0
        for p in self.parameters():
            p.data = flat[offset : offset + p.numel()].view(p.shape)
            p.grad = flat_grad[offset : offset + p.numel()].view(p.shape)
            offset += p.numel()

    def grad_shard(self) -> PopulationNet:
        """A net on the same weights (the same memory) with a gradient buffer of its own, to
        compute the gradient of part of a minibatch on another thread."""
        shard = copy.deepcopy(self)
        shard._bind(self.flat, torch.zeros_like(self.flat_grad))
        return shard

    def precompute(self) -> _Tables:
        """What depends on the weights only: compute once per rollout, once per minibatch."""
        k, w = self.k, self.w_in.detach()
        w = w.reshape(k * self.n_cells, -1, w.shape[-1])  # (K*HW, 26, 2h)
        rows = torch.matmul(self.table, w).reshape(k, self.n_cells, self.n_plain, -1)
        base_rows = rows[:, self._cells, self.base]  # (K, HW, 2h)
        delta = (rows - base_rows[:, :, None]).reshape(-1, rows.shape[-1])
        urgency = w.reshape(k, self.n_cells, -1, w.shape[-1])[:, :, URGENCY].sum(1)
        b_in = self.b_in.detach()[:, 0]
        return _Tables(
            rows.reshape(-1, rows.shape[-1]), delta, base_rows.sum(1) + b_in, b_in, urgency,
            *self._heads(),
        )  # fmt: skip

    def _changed_cells(self, codes: torch.Tensor) -> _ChangedCells:
        k, n, hw = codes.shape
        urgent = codes[:, :, 0] >= self.n_plain  # urgency is on in every cell or in none
        plain = codes - urgent[..., None] * self.n_plain
        flat = (plain != self.base).view(-1).nonzero().squeeze(1)
        sample = flat // hw  # = k * n + sample index within member k
        rows = ((sample // n) * hw + flat % hw) * self.n_plain + plain.view(-1)[flat]
        counts = torch.bincount(sample, minlength=k * n)
        return _ChangedCells(urgent[..., None].float(), rows, sample, counts.cumsum(0) - counts)

    def _layers(
        self, codes: torch.Tensor, pre: _Tables | None, sparse: bool
    ) -> tuple[_ChangedCells | None, list[torch.Tensor]]:
        """Every layer's activations: (K, N, 2h) first (actor and critic side by side), then
        (2K, N, h) per hidden layer and (2K, 6, N) outputs, transposed (BLAS is several times
        faster at that shape; the critic members' value is in row 0).

        `sparse` looks up only the changed cells (`_changed_cells`, which the backward pass
        needs); otherwise every cell's row is looked up, fewer operations for small batches."""
        k, n, hw = codes.shape
        pre = self.precompute() if pre is None else pre
        if sparse:
            changed = self._changed_cells(codes)
            x = F.embedding_bag(changed.rows, pre.delta, changed.offsets, mode="sum")
            x = x.view(k, n, -1).add_(pre.base_sum[:, None])
            urgent = changed.urgent
        else:
            changed = None
            urgent = (codes[:, :, :1] >= self.n_plain).float()
            rows = codes - (urgent * self.n_plain).long() + self._row_offsets
            x = F.embedding_bag(rows.view(k * n, hw), pre.rows, mode="sum")
            x = x.view(k, n, -1).add_(pre.b_in[:, None])
        x.addcmul_(urgent, pre.urgency[:, None])
        acts = [_tanh_(x)]
        x = torch.cat(x.chunk(2, dim=-1))  # (2K, N, h)
        for w_h, b_h in zip(self.w_hidden, self.b_hidden, strict=True):
            acts.append(x)
            x = _tanh_(torch.baddbmm(b_h.detach(), x, w_h.detach()))
        acts.append(x)
        acts.append(torch.baddbmm(pre.b_head, pre.w_head, x.transpose(1, 2)))
        return changed, acts

    def _heads(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor and critic output layers as one transposed batch: (2K, 6, h) weights and
        (2K, 6, 1) biases, the critic's in row 0."""
        pad = self.w_actor.shape[-1] - 1
        w = torch.cat([self.w_actor.detach(), F.pad(self.w_critic.detach(), (0, pad))])
        b = torch.cat([self.b_actor.detach(), F.pad(self.b_critic.detach(), (0, pad))])
        return w.transpose(1, 2), b.transpose(1, 2)

    @torch.no_grad()
    def forward(self, codes: torch.Tensor, pre=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(K, N, H*W) int64 cell codes -> ((K, N, 6) logits, (K, N) values); no autograd (the
        update computes its gradients itself, `ppo_grads`).

        `pre` is `precompute()`'s result, to reuse while the weights do not change."""
        if kernels.library() is not None:
            return kernels.forward(self, codes)[:2]
        out = self._layers(codes, pre, sparse=False)[1][-1]
        return out[: self.k].transpose(1, 2), out[self.k :, 0]

    def logits(self, codes: torch.Tensor, pre=None) -> torch.Tensor:
        return self.forward(codes, pre)[0]

    @torch.no_grad()
    def act(self, codes: torch.Tensor, gen: torch.Generator, pre=None):
        """Sampled actions (K, N), their log-probabilities and the values of (K, N, H*W) codes:
        one call into the kernels where they are built (`_sample`'s draws, the same sampling)."""
        if kernels.library() is not None:
            u = torch.rand((*codes.shape[:2], self.w_actor.shape[-1]), generator=gen)
            _, value, action, logp = kernels.forward(self, codes, u)
            return action, logp, value
        logits, value = self.forward(codes, pre)
        return (*_sample(logits, gen), value)

    @torch.no_grad()
    def ppo_grads(self, samples: Minibatch, index: torch.Tensor, config: PPOConfig) -> torch.Tensor:
        """Write into every parameter's `.grad` the gradient of the PPO loss of the minibatch
        samples[:, index] (index (N,)), summed over members: each member's loss is the mean over
        the minibatch, its advantages normalised over the minibatch. Returns (3, K) policy loss,
        value loss and entropy.

        The backward pass is written out by hand: for a net this small, autograd's bookkeeping
        costs more than the arithmetic. `kernels.c` computes it in C where it can be built,
        `_ppo_grads_torch` otherwise; `tests/test_ppo.py` checks both against autograd on the
        dense networks."""
        if kernels.library() is not None:
            c, c_batch = config, kernels.batch(samples, index.contiguous())
            return kernels.ppo_grads([self], c_batch, c.clip, c.ent_coef, c.vf_coef)
        return self._ppo_grads_torch(samples, index, config, (0, len(index)))

    @torch.no_grad()
    def _ppo_grads_torch(
        self, samples: Minibatch, index: torch.Tensor, config: PPOConfig, part: tuple[int, int]
    ) -> torch.Tensor:
        """`ppo_grads` in torch, for the terms of index[begin:end] only (part = (begin, end)),
        so that the parts of a minibatch, computed on threads, sum to the whole."""
        begin, end = part
        adv = samples.adv[:, index]
        mean, std = adv.mean(1, keepdim=True), adv.std(1, keepdim=True)
        batch = Minibatch(*(x[:, index[begin:end]] for x in samples))
        batch = batch._replace(adv=(batch.adv - mean) / (std + 1e-8))
        k, n, _ = batch.codes.shape
        total = len(index)
        pre = self.precompute()
        changed, acts = self._layers(batch.codes, pre, sparse=True)
        out = acts[-1]  # (2K, 6, N)
        logits, value = out[:k], out[k:, 0]
        logp_all = _log_softmax(logits, dim=1)
        p = logp_all.exp()
        ratio = torch.exp(logp_all.gather(1, batch.act[:, None])[:, 0] - batch.logp)
        adv = batch.adv
        surr = ratio * adv
        surr_clipped = ratio.clamp(1 - config.clip, 1 + config.clip) * adv
        policy_loss = -torch.min(surr, surr_clipped).sum(1) / total
        entropy = -(p * logp_all).sum(1)
        v_clipped = batch.val + (value - batch.val).clamp(-config.clip, config.clip)
        err, err_clipped = value - batch.ret, v_clipped - batch.ret
        loss_v, loss_v_clipped = err.square(), err_clipped.square()
        value_loss = 0.5 * torch.max(loss_v, loss_v_clipped).sum(1) / total

        # d loss / d logits: the clipped surrogate passes gradient where it is the smaller
        # (ties count fully, as the clamp's gradient is 1 inside the range), entropy's is
        # p (log p + H).
        g_logp = (surr <= surr_clipped) * surr * (-1.0 / total)
        g_out = torch.zeros_like(out)
        g_logits = g_out[:k]
        torch.mul(p, logp_all + entropy[:, None], out=g_logits)
        g_logits.mul_(config.ent_coef / total).sub_(g_logp[:, None] * p)
        g_logits.scatter_add_(1, batch.act[:, None], g_logp[:, None])
        # d loss / d value: torch.max splits ties in half; the clipped value's gradient is zero
        # outside the clip range.
        inside = (value - batch.val).abs() <= config.clip
        g_clipped = err_clipped * inside
        g_value = torch.where(
            loss_v > loss_v_clipped,
            err,
            torch.where(loss_v < loss_v_clipped, g_clipped, 0.5 * (err + g_clipped)),
        )
        g_out[k:, 0] = g_value * (config.vf_coef / total)

        w_head = pre.w_head
        g_w_head = torch.bmm(g_out, acts[-2]).transpose(1, 2)  # (2K, h, 6)
        g_b_head = g_out.sum(2)[:, None]  # (2K, 1, 6)
        self.w_actor.grad.copy_(g_w_head[:k])
        self.b_actor.grad.copy_(g_b_head[:k])
        self.w_critic.grad.copy_(g_w_head[k:, :, :1])
        self.b_critic.grad.copy_(g_b_head[k:, :, :1])
        g = torch.bmm(g_out.transpose(1, 2), w_head)  # (2K, N, h)
        for i in reversed(range(len(self.w_hidden))):
            g = _tanh_backward(g, acts[i + 2])
            torch.bmm(acts[i + 1].transpose(1, 2), g, out=self.w_hidden[i].grad)
            torch.sum(g, 1, keepdim=True, out=self.b_hidden[i].grad)
            g = torch.bmm(g, self.w_hidden[i].detach().transpose(1, 2))
        g = _tanh_backward(torch.cat(g.chunk(2), dim=-1), acts[0])  # (K, N, 2h)
        self._first_layer_grads(g, changed)
        return torch.stack([policy_loss, value_loss, entropy.sum(1) / total])

    def _first_layer_grads(self, g: torch.Tensor, changed: _ChangedCells) -> None:
        """Gradients of w_in and b_in from g = d loss / d first pre-activation (K, N, 2h)."""
        k, n, h2 = g.shape
        g_bias = g.sum(1)  # (K, 2h): reaches every base row, and the bias
        g_urgency = torch.bmm(changed.urgent.transpose(1, 2), g)[:, 0]
        # d / d delta rows: the sum of g over the samples that looked each row up, as one
        # embedding bag over g with the lookups grouped by row.
        order = _group_order(changed.rows)
        per_row = torch.bincount(changed.rows, minlength=k * self.n_cells * self.n_plain)
        g_delta = F.embedding_bag(
            changed.sample[order], g.view(k * n, h2), per_row.cumsum(0) - per_row, mode="sum"
        ).view(k, self.n_cells, self.n_plain, h2)
        g_delta[:, self._cells, self.base] += g_bias[:, None] - g_delta.sum(2)
        g_w = self.w_in.grad.view(k * self.n_cells, -1, h2)
        torch.matmul(self.table.T, g_delta.view(k * self.n_cells, self.n_plain, h2), out=g_w)
        g_w.view(k, self.n_cells, -1, h2)[:, :, URGENCY] += g_urgency[:, None]
        self.b_in.grad.copy_(g_bias[:, None])

    def clip_grads(self, max_norm: float) -> None:
        """Scale each member's gradient so that its global norm is at most max_norm."""
        if self.k == 1:
            norm = torch.linalg.vector_norm(self.flat_grad)
            self.flat_grad.mul_((max_norm / (norm + 1e-6)).clamp_(max=1.0))
            return
        grads = [p.grad.view(-1, self.k, p[0].numel()) for p in self.parameters()]
        sq = sum(torch.linalg.vector_norm(g, dim=(0, 2)).square_() for g in grads)
        scale = (max_norm / (sq.sqrt_() + 1e-6)).clamp_(max=1.0)
        for g in grads:
            g.mul_(scale[:, None])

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


class _Adam:
    """torch.optim.Adam over a PopulationNet's flat weights, with each member's gradient norm
    clipped first, in one pass (`kernels.c`) or in torch where the kernels are not built.

    `step` takes the gradient as the sum of those of several nets on the same weights (one per
    thread, see `_minibatch_grads`)."""

    def __init__(self, net: PopulationNet, eps: float = 1e-5, betas=(0.9, 0.999)) -> None:
        self.net, self.eps, self.betas = net, eps, betas
        self.m, self.v = torch.zeros_like(net.flat), torch.zeros_like(net.flat)
        self.steps = 0
        # Runs of weights, each of one member: (start, length, member, first-layer row or -1).
        # The first layer's rows are runs of their own, for the kernels to skip those that no
        # observation has reached (see kernels.c's adam_step).
        runs, offset = [], 0
        for p in net.parameters():
            rows = p.shape[0] * (p.shape[1] if p is net.w_in else 1)
            length = p.numel() // rows
            runs += [
                (offset + j * length, length, j // (rows // p.shape[0]) % net.k,
                 j if p is net.w_in else -1)
                for j in range(rows)
            ]  # fmt: skip
            offset += p.numel()
        self.runs = torch.tensor(runs, dtype=torch.int64).T.contiguous()
        self.active = torch.zeros(net.w_in.shape[0] * net.w_in.shape[1], dtype=torch.uint8)

    def step(self, lr: float, max_norm: float, shards: Sequence[PopulationNet]) -> None:
        self.steps += 1
        if kernels.library() is not None:
            kernels.adam_step(
                shards, self.active, self.runs, max_norm, self.net.flat, self.m, self.v, lr,
                self.betas, self.eps, self.steps,
            )  # fmt: skip
            return
        grads = [s.flat_grad for s in shards]
        for g in grads[1:]:
            grads[0] += g
        self.net.clip_grads(max_norm)
        g, (beta1, beta2) = grads[0], self.betas
        self.m.lerp_(g, 1 - beta1)
        self.v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
        step_size = lr / (1 - beta1**self.steps)
        denom = (self.v.sqrt() / (1 - beta2**self.steps) ** 0.5).add_(self.eps)
        self.net.flat.addcdiv_(self.m, denom, value=-step_size)

    def state_dict(self) -> dict:
        return {"m": self.m, "v": self.v, "steps": self.steps}

    def load_state_dict(self, state: dict) -> None:
        self.m.copy_(state["m"])
        self.v.copy_(state["v"])
        self.steps = state["steps"]
        # The first-layer rows that a gradient has reached are those with second moments.
        v_in = self.v[: self.net.w_in.numel()].view(self.active.numel(), -1)
        self.active.copy_((v_in != 0).any(1))


class PartnerPool:
    """Frozen partners for best-response training, each game played with one of them.

    Args:
        members: the partners (M): networks of our trainers (`nets.ActorCritic`, or a
            `nets.PolicyAgent` around one), run batched in one `PopulationNet`, or any other
            agent (`ahtbench.Agent`: reset(n_games, seed), act(obs)), e.g. a behaviour-cloned
            human, which plays its games from their observations as it does when evaluated.
        layout: the layout they play.
        speeds: (S,) probabilities of acting (else STAY), one drawn per game and episode; [1.0]
            for plain partners, e.g. [0, 0.25, 0.5, 0.75, 1] for the speed prior H_speed.
        names: one label per member, for manifests.
    """

    def __init__(
        self,
        members: Sequence,
        layout,
        speeds: Sequence[float] = (1.0,),
        names: Sequence[str] = (),
    ) -> None:
        layout = get_layout(layout)
        self.layout = layout
        self.k = len(members)
        nets_of = [m.model if isinstance(m, nets.PolicyAgent) else m for m in members]
        self.policy_index = [j for j, m in enumerate(nets_of) if isinstance(m, nets.ActorCritic)]
        self.agent_index = [j for j in range(self.k) if j not in self.policy_index]
        self.agents = [members[j] for j in self.agent_index]
        self.net = None
        if self.policy_index:
            policies = [nets_of[j] for j in self.policy_index]
            base = engine.rules(layout).initial_cells
            self.net = PopulationNet.from_members(policies, base).eval()
            with torch.no_grad():
                self.pre = self.net.precompute()
        self.speeds = np.asarray(speeds, np.float64)
        self.names = tuple(names) or tuple(f"member {j}" for j in range(self.k))

    @classmethod
    def from_checkpoints(cls, paths: Sequence[str | Path], speeds: Sequence[float] = (1.0,)):
        loaded = [nets.load_policy(p) for p in paths]
        layouts = {manifest.layout for _, manifest in loaded}
        if len(layouts) != 1:
            raise ValueError(f"partners must share one layout; got {sorted(layouts)}")
        return cls([m for m, _ in loaded], layouts.pop(), speeds, [str(p) for p in paths])

    def reset_agents(self, n_games: int, rng: np.random.Generator) -> None:
        """A new episode for the agent members, each over the games it plays (seeds from `rng`;
        nothing is drawn when every member is a network, so such runs are unchanged)."""
        for agent in self.agents:
            agent.reset(n_games // self.k, int(rng.integers(2**31)))

    def agent_state(self) -> bytes | None:
        """The agent members as they are now (their random generators and histories), for a
        run's resume state."""
        return pickle.dumps(self.agents) if self.agents else None

    def restore_agents(self, state: bytes | None) -> None:
        if state is not None:
            self.agents = pickle.loads(state)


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


def _sample(logits: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Categorical samples by the Gumbel-max trick (one random draw, no normalisation), and
    their log-probabilities."""
    u = torch.rand(logits.shape, generator=gen)
    action = (logits - torch.log(-torch.log(u.clamp_(1e-12, 1.0)))).argmax(-1)
    return action, _log_softmax(logits).gather(-1, action[..., None])[..., 0]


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
    torch.set_num_threads(1)  # the update runs one thread per core itself, see _minibatch_grads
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
    optimizer = _Adam(net)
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
                    joint[games, 1 - learner_seat] = _partner_actions(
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
    whose gradients sum to the minibatch's."""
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


def _partner_actions(
    pool: PartnerPool,
    codes: np.ndarray,
    partner_games: np.ndarray,
    speed: np.ndarray,
    gen: torch.Generator,
) -> np.ndarray:
    """Actions of the partner in every game, from the partner seat's (G, H*W) cell codes.

    `partner_games` is a permutation of the G games, drawn anew every episode: member j of the
    M partners plays games partner_games[j * G/M : (j + 1) * G/M], so each game's partner is
    drawn at random from the pool and each member plays the same number of games (one batch).
    """
    m, per = pool.k, len(codes) // pool.k
    games_of = partner_games.reshape(m, per)
    a = np.empty(len(codes), np.int64)
    if pool.net is not None:
        played = games_of[pool.policy_index].reshape(-1)
        x = torch.from_numpy(np.ascontiguousarray(codes[played]).reshape(pool.net.k, per, -1))
        with torch.no_grad():
            a[played] = pool.net.act(x, gen, pool.pre)[0].reshape(-1).numpy()
    if pool.agents:
        shape = (per, *observation_shape(pool.layout))
        for j, agent in zip(pool.agent_index, pool.agents, strict=True):
            obs = encoding_table()[codes[games_of[j]]].reshape(shape)
            a[games_of[j]] = validate_actions(agent.act(obs), per, f"partner {pool.names[j]}")
    acts = torch.rand(len(codes), generator=gen).numpy() < speed
    return np.where(acts, a, Action.STAY)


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
    "Snapshot",
    "TrainResult",
    "config_dict",
    "save_curve",
    "train",
]
