"""Adam over a PopulationNet's flat weights, with each member's gradient norm clipped first."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ahtbench.train import kernels
from ahtbench.train.population_net import PopulationNet


class FlatAdam:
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
