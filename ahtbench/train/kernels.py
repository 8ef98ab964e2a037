"""The trainer's fused CPU kernels (`kernels.c`, built by `ahtbench.native`): the population
network's forward pass, sampling, self-play rollouts, the PPO gradient, the optimiser step, a
whole update in one call, and GAE.

Where they cannot be built, `library()` is None and ppo.py runs the same computation in torch.
"""

from __future__ import annotations

import ctypes
import functools
import weakref
from ctypes import POINTER, c_float, c_int, c_void_p
from pathlib import Path

import numpy as np
import torch

from ahtbench import native
from ahtbench.overcooked import engine
from ahtbench.overcooked.observe import c_cell_codes

SOURCE = Path(__file__).with_name("kernels.c")


class _Net(ctypes.Structure):
    _fields_ = [
        *((name, c_int) for name in ("K", "HW", "n_plain", "n_channels", "urgency")),
        ("n_actions", c_int),
        ("n_layers", c_int),
        ("widths", POINTER(c_int)),
        *((name, c_void_p) for name in ("base", "table", "diff_start", "diff_row", "diff_val")),
        *((name, c_void_p) for name in ("w_in", "b_in")),
        ("w_hidden", POINTER(c_void_p)),
        ("b_hidden", POINTER(c_void_p)),
        ("w_actor", c_void_p),
        ("b_actor", c_void_p),
        ("w_critic", c_void_p),
        ("b_critic", c_void_p),
    ]


class _Batch(ctypes.Structure):
    _fields_ = [
        *((name, c_void_p) for name in ("codes", "act", "logp", "adv", "ret", "val", "index")),
        ("n_samples", ctypes.c_long),
        ("N", c_int),
    ]


class _Game(ctypes.Structure):
    _fields_ = [
        *((name, c_void_p) for name in ("step", "cell_codes", "rules")),
        *((name, c_int) for name in ("horizon", "urgency_steps", "urgent", "player", "n_items")),
        ("other", c_int),
    ]


class _Games(ctypes.Structure):
    _fields_ = [(name, c_void_p) for name in ("pos", "facing", "held", "cells", "time")]


class _Grads(ctypes.Structure):
    _fields_ = [
        ("w_in", c_void_p),
        ("b_in", c_void_p),
        ("w_hidden", POINTER(c_void_p)),
        ("b_hidden", POINTER(c_void_p)),
        *((name, c_void_p) for name in ("w_actor", "b_actor", "w_critic", "b_critic", "stats")),
        ("touched", c_void_p),
    ]


@functools.cache
def library() -> ctypes.CDLL | None:
    """The compiled kernels, or None where they cannot be built (see `status`)."""
    lib = native.load(SOURCE)
    if lib is None:
        return None
    lib.set_threads.argtypes = [c_int]
    lib.set_threads.restype = c_int
    lib.forward.argtypes = [POINTER(_Net), c_int, *[c_void_p] * 6, c_int]
    lib.forward.restype = c_int
    lib.rollout.argtypes = [POINTER(_Net), POINTER(_Game), POINTER(_Games), c_int, c_int]
    lib.rollout.argtypes += [*[c_void_p] * 7, c_int]
    lib.rollout.restype = c_int
    lib.ppo_grads.argtypes = [POINTER(_Net), POINTER(_Batch), c_int, POINTER(_Grads)]
    lib.ppo_grads.argtypes += [c_float] * 3
    lib.ppo_grads.restype = c_int
    lib.adam_step.argtypes = [c_int, *[c_void_p] * 3, c_int, c_void_p, c_int, c_float]
    lib.adam_step.argtypes += [*[c_void_p] * 4, *[c_float] * 4, ctypes.c_int64]
    lib.adam_step.restype = None
    lib.ppo_update.argtypes = [POINTER(_Net), POINTER(_Batch), c_void_p, *[c_int] * 4]
    lib.ppo_update.argtypes += [c_void_p, *[c_float] * 3, *[c_void_p] * 3, c_int, c_void_p]
    lib.ppo_update.argtypes += [c_float, *[c_void_p] * 3, *[c_float] * 4, ctypes.c_int64, c_void_p]
    lib.ppo_update.restype = c_int
    lib.gae.argtypes = [c_int, c_int, ctypes.c_long, *[c_void_p] * 4, c_float, c_void_p]
    lib.gae.restype = None
    return lib


_threads = 1


def set_threads(n: int) -> int:
    """Let the kernels use n threads (the caller's and n - 1 workers of their own, which spin a
    little between calls); returns how many they have."""
    global _threads
    _threads = library().set_threads(n)
    return _threads


def status() -> str:
    """'c' where the kernels run, else 'torch' and why."""
    return native.status(SOURCE, "torch")


def _pointers(tensors) -> ctypes.Array:
    return (c_void_p * len(tensors))(*(t.data_ptr() for t in tensors))


def _diffs(table: torch.Tensor, base: torch.Tensor):
    """Where each cell's table row for each code differs from its base code's, as kernels.c's
    Net wants it: diff_start (HW * codes + 1,) int32, diff_row and diff_val."""
    t, b = table.numpy(), base.numpy()
    diff = t[None, :, :] - t[b][:, None, :]  # (HW, codes, channels)
    cell, _, channel = np.nonzero(diff)  # in (cell, code, channel) order
    counts = np.count_nonzero(diff, axis=2).reshape(-1)
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    row = (cell * t.shape[1] + channel).astype(np.int32)
    return torch.from_numpy(start), torch.from_numpy(row), torch.from_numpy(diff[diff != 0])


class _View:
    """A PopulationNet's shape and its weight and gradient pointers, built once per net."""

    def __init__(self, net) -> None:
        widths = [net.w_in.shape[-1] // 2] + [w.shape[-1] for w in net.w_hidden]
        # The structs hold raw pointers into these.
        self.keep = (net.base.contiguous(), net.table.contiguous(), *_diffs(net.table, net.base))
        self.flat = net.flat.data_ptr()
        self.net = _Net(
            K=net.k,
            HW=net.n_cells,
            n_plain=net.n_plain,
            n_channels=net.table.shape[1],
            urgency=net.urgency_channel,
            n_actions=net.w_actor.shape[-1],
            n_layers=len(widths),
            widths=(c_int * len(widths))(*widths),
            base=self.keep[0].data_ptr(),
            table=self.keep[1].data_ptr(),
            diff_start=self.keep[2].data_ptr(),
            diff_row=self.keep[3].data_ptr(),
            diff_val=self.keep[4].data_ptr(),
            w_in=net.w_in.data_ptr(),
            b_in=net.b_in.data_ptr(),
            w_hidden=_pointers(net.w_hidden),
            b_hidden=_pointers(net.b_hidden),
            w_actor=net.w_actor.data_ptr(),
            b_actor=net.b_actor.data_ptr(),
            w_critic=net.w_critic.data_ptr(),
            b_critic=net.b_critic.data_ptr(),
        )
        self.stats = torch.zeros(3, net.k)
        self.touched = torch.zeros(net.w_in.shape[0] * net.w_in.shape[1], dtype=torch.uint8)
        self.grads = _Grads(
            w_in=net.w_in.grad.data_ptr(),
            b_in=net.b_in.grad.data_ptr(),
            w_hidden=_pointers([w.grad for w in net.w_hidden]),
            b_hidden=_pointers([b.grad for b in net.b_hidden]),
            w_actor=net.w_actor.grad.data_ptr(),
            b_actor=net.b_actor.grad.data_ptr(),
            w_critic=net.w_critic.grad.data_ptr(),
            b_critic=net.b_critic.grad.data_ptr(),
            stats=self.stats.data_ptr(),
            touched=self.touched.data_ptr(),
        )


_views: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _view(net) -> _View:
    view = _views.get(net)
    if view is None or view.flat != net.flat.data_ptr():
        view = _views[net] = _View(net)
    return view


def _check(code: int, what: str) -> None:
    if code != 0:
        raise MemoryError(f"{SOURCE.name}: {what} failed (out of memory or unsupported shape)")


def forward(net, codes: torch.Tensor, u: torch.Tensor | None = None):
    """PopulationNet.forward in C: (K, N, HW) int64 codes -> (K, N, A) logits, (K, N) values;
    given uniform draws u (K, N, A), also the Gumbel-max actions (K, N) and their
    log-probabilities (as population_net._sample)."""
    view = _view(net)
    codes = codes.contiguous()
    k, n, _ = codes.shape
    logits, values = torch.empty(k, n, view.net.n_actions), torch.empty(k, n)
    action = logp = None
    if u is not None:
        u, action, logp = u.contiguous(), torch.empty(k, n, dtype=torch.int64), torch.empty(k, n)
    args = [x.data_ptr() if x is not None else None for x in (logits, values, u, action, logp)]
    _check(library().forward(view.net, n, codes.data_ptr(), *args, _threads), "forward")
    return (logits, values) if u is None else (logits, values, action, logp)


@functools.cache
def _game(layout) -> tuple[_Game, object] | None:
    """kernels.c's Game for a layout (and the rules it points to), or None where engine.c or
    observe.c cannot be built."""
    step, codes = engine.c_step(layout), c_cell_codes()
    if step is None or codes is None:
        return None
    (step_fn, rules), (codes_fn, constants) = step, codes
    return _Game(step_fn, codes_fn, ctypes.addressof(rules), *constants), rules


def can_roll_out(layout) -> bool:
    """Whether `rollout` runs for this layout: the kernels, engine.c and observe.c all built."""
    return library() is not None and _game(layout) is not None


def rollout(net, state, u, obs, act, logp, value):
    """T self-play steps of K * g games in C (kernels.c's rollout), member k playing both seats of
    games [k*g, (k+1)*g), as ppo._train's loop plays them: from `state` (an engine.State), with
    uniform draws u (T, K, 2g, A) for the Gumbel-max actions. Writes the codes seen, actions,
    their log-probabilities and values into obs (T, K, 2g, HW), act, logp and value (T, K, 2g),
    contiguous tensors. Returns the new state, rewards (T, K*g) and shaped rewards
    (T, K*g, 2)."""
    game, _ = _game(state.layout)
    t, k, two_g, _ = u.shape
    n = state.n_games
    assert n == k * two_g // 2 and all(x.is_contiguous() for x in (u, obs, act, logp, value))
    arrays = (state.pos, state.facing, state.held, state.cells, state.time)
    dtypes = (np.int64, np.int64, np.int64, np.uint8, np.int64)
    # The state copied (a State's arrays are never changed) and room for the next one.
    start = [np.array(x, d, order="C") for x, d in zip(arrays, dtypes, strict=True)]
    buffers = [start, [np.empty_like(x) for x in start]]
    games = (_Games * 2)(*(_Games(*(x.ctypes.data for x in b)) for b in buffers))
    reward, shaped = np.empty((t, n), np.float32), np.empty((t, n, 2), np.float32)
    tensors = (u, obs, act, logp, value)
    _check(
        library().rollout(
            _view(net).net, game, games, t, two_g // 2, *(x.data_ptr() for x in tensors),
            reward.ctypes.data, shaped.ctypes.data, _threads,
        ),
        "rollout",
    )  # fmt: skip
    pos, facing, held, cells, time = buffers[t % 2]
    return engine.State(state.layout, pos, facing, held, cells, time), reward, shaped


def batch(samples, index: torch.Tensor) -> _Batch:
    """The minibatch samples[:, index] for `ppo_grads` (samples: a population_net.Minibatch of
    contiguous (K, n) arrays; the struct points into them and into index, which must outlive
    it)."""
    assert all(x.is_contiguous() for x in samples) and index.is_contiguous()
    return _Batch(
        *(x.data_ptr() for x in samples), index.data_ptr(), samples.act.shape[1], len(index)
    )


def ppo_grads(shards, c_batch: _Batch, clip, ent_coef, vf_coef) -> torch.Tensor:
    """PopulationNet.ppo_grads in C, the minibatch split over len(shards) threads: part p's
    gradient goes into shards[p]'s `.grad` views (nets on the same weights; their gradients sum
    to the minibatch's, see adam_step). Returns the (3, K) losses."""
    views = [_view(s) for s in shards]
    grads = (_Grads * len(views))(*(v.grads for v in views))
    _check(
        library().ppo_grads(views[0].net, c_batch, len(views), grads, clip, ent_coef, vf_coef),
        "ppo_grads",
    )
    return views[0].stats.clone()


def adam_step(shards, active, runs, max_norm: float, param, m, v, lr, betas, eps, step: int):
    """Sum the gradients of the nets `shards` (their `ppo_grads` ran last in C), clip each
    member's norm to max_norm and take one Adam step on param (flat buffers, see kernels.c's
    adam_step for runs (4, R) and active)."""
    views = [_view(s) for s in shards]
    scale = torch.empty(shards[0].k)
    library().adam_step(
        len(shards), _pointers([s.flat_grad for s in shards]),
        _pointers([w.touched for w in views]), active.data_ptr(), runs.shape[1], runs.data_ptr(),
        shards[0].k, max_norm, scale.data_ptr(), param.data_ptr(), m.data_ptr(), v.data_ptr(),
        lr, betas[0], betas[1], eps, step,
    )  # fmt: skip


def ppo_update(shards, samples, order, size: int, min_part: int, config, adam, lr: float):
    """A whole PPO update in one call (kernels.c's ppo_update): for each row of order (epochs,
    n), its minibatches of `size` samples (torch's chunks of it), each one's gradient split over
    the shards' threads and an Adam step of `adam` (optimizer.FlatAdam, whose step count moves on).
    Returns the (3,) sum over minibatches of the members' mean losses."""
    views = [_view(s) for s in shards]
    order = order.contiguous()
    c_batch = batch(samples, order[0])
    stats = torch.empty(3)
    _check(
        library().ppo_update(
            views[0].net, c_batch, order.data_ptr(), order.shape[0], size, min_part, len(views),
            (_Grads * len(views))(*(v.grads for v in views)), config.clip, config.ent_coef,
            config.vf_coef, _pointers([s.flat_grad for s in shards]),
            _pointers([v.touched for v in views]), adam.active.data_ptr(), adam.runs.shape[1],
            adam.runs.data_ptr(), config.max_grad_norm, shards[0].flat.data_ptr(),
            adam.m.data_ptr(), adam.v.data_ptr(), lr, *adam.betas, adam.eps, adam.steps,
            stats.data_ptr(),
        ),
        "ppo_update",
    )  # fmt: skip
    adam.steps += order.shape[0] * -(-order.shape[1] // size)
    return stats


def gae(reward, done, value, gamma, lam: float) -> torch.Tensor:
    """Advantages (T, K, P) from rewards and dones (T, K, P), values (T + 1, K, P) and the
    members' gammas (K)."""
    t, k, p = reward.shape
    parts = [x.contiguous() for x in (reward, done, value, gamma)]
    adv = torch.empty(t, k, p)
    library().gae(t, k, p, *(x.data_ptr() for x in parts), lam, adv.data_ptr())
    return adv
