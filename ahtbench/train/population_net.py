"""The population network: K independent IPPO-FF actor-critics evaluated as one batched
network on cell codes, with the PPO loss's gradient written out by hand (`PopulationNet`), and
the sampling its torch path uses. ppo.py trains it; kernels.c computes the same in C.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ahtbench import nets
from ahtbench.overcooked.observe import encoding_table
from ahtbench.train import kernels
from ahtbench.train.config import PPOConfig

URGENCY = 25  # the urgency channel of the observation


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


def _sample(logits: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Categorical samples by the Gumbel-max trick (one random draw, no normalisation), and
    their log-probabilities."""
    u = torch.rand(logits.shape, generator=gen)
    action = (logits - torch.log(-torch.log(u.clamp_(1e-12, 1.0)))).argmax(-1)
    return action, _log_softmax(logits).gather(-1, action[..., None])[..., 0]
