"""A trained MLP as data plus a C kernel (`mlp_kernel.c`): the fixed players' forward pass in one
call per step, bit for bit what torch computes.

`FrozenMLP` copies the weights of a torch ``Sequential`` of Linear layers with tanh or ReLU
between them. Before it computes anything in C it checks the kernel against torch on probe
inputs; where they differ in one bit (another BLAS, another CPU), where the C file cannot be
built, or for a batch below `MIN_ROWS` (where MKL takes another path), it runs the torch module
it was given, so its results are torch's everywhere. Weights are copied once: use it for frozen
networks (checkpoints), never for one still training.

`sample_softmax` draws the players' actions from their logits (`nets.sample_actions`) in the
same file, with numpy's arithmetic, where a probe finds numpy's actions.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
from ctypes import POINTER, c_int, c_longlong, c_void_p
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ahtbench import native

SOURCE = Path(__file__).with_name("mlp_kernel.c")
MIN_ROWS = 4  # MKL's sgemm sums in another order for 1 to 3 rows
# torch's tanh: MKL's vmsTanh(n, in, out, VML_HA | VML_FTZDAZ_OFF | VML_ERRMODE_IGNORE)
_TANH_MODE = 0x2 | 0x140000 | 0x100
_ACTIVATIONS = {nn.Tanh: 0, nn.ReLU: 1}
# `FrozenMLP._fingerprint` -> whether the kernel computed torch's bits on the probes
_VERDICTS: dict[str, bool] = {}


class _Mlp(ctypes.Structure):
    _fields_ = [
        ("n_layers", c_int),
        ("sizes", POINTER(c_int)),
        ("w", POINTER(c_void_p)),
        ("b", POINTER(c_void_p)),
        ("relu", c_int),
        ("tanh", c_void_p),
        ("tanh_mode", c_longlong),
    ]


@functools.cache
def library() -> ctypes.CDLL | None:
    lib = native.load(SOURCE)
    if lib is not None:
        lib.mlp_forward.argtypes = [POINTER(_Mlp), c_int, c_void_p, c_void_p, c_void_p, c_void_p]
        lib.mlp_forward.restype = c_int
        lib.sample_softmax.argtypes = [c_int, c_int, c_void_p, c_void_p, c_void_p]
        lib.sample_softmax.restype = None
    return lib


@functools.cache
def _torch_tanh() -> int | None:
    """The address of the tanh torch calls (MKL's vmsTanh inside libtorch_cpu), or None."""
    try:
        lib = ctypes.CDLL(str(Path(torch.__file__).parent / "lib" / "libtorch_cpu.so"))
        return ctypes.cast(lib.vmsTanh, c_void_p).value
    except (OSError, AttributeError):
        return None


def sample_softmax_numpy(logits: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(B, A) logits and (B,) uniform draws in [0, 1) -> (B,) int64 actions from their softmax:
    the first action whose running sum of probabilities (unnormalised, in float64) exceeds the
    draw times their total."""
    logits = np.asarray(logits, np.float64)
    probs = np.exp(logits - logits.max(axis=1, keepdims=True))
    cdf = np.cumsum(probs, axis=1)
    u = u * cdf[:, -1]
    return np.minimum((cdf < u[:, None]).sum(axis=1), logits.shape[1] - 1)


def sample_softmax(logits: np.ndarray, u: np.ndarray) -> np.ndarray:
    """`sample_softmax_numpy`'s actions, from the C kernel where it computes them bit for bit
    (float32 logits, a C library whose exp is numpy's: checked once per process)."""
    logits = np.asarray(logits)
    if (
        logits.dtype == np.float32
        and logits.ndim == 2
        and 0 < logits.shape[1] <= _MAX_ACTIONS
        and logits.shape[0] == len(u)
        and _c_sampler_agrees()
    ):
        return _sample_c(logits, np.asarray(u, np.float64))
    return sample_softmax_numpy(logits, u)


_MAX_ACTIONS = 256  # sample_softmax's row buffer in mlp_kernel.c


def _sample_c(logits: np.ndarray, u: np.ndarray) -> np.ndarray:
    logits, u = np.ascontiguousarray(logits), np.ascontiguousarray(u)
    action = np.empty(len(logits), np.int64)
    library().sample_softmax(
        len(logits),
        logits.shape[1],
        native.pointer(logits),
        native.pointer(u),
        native.pointer(action),
    )
    return action


@functools.cache
def _c_sampler_agrees() -> bool:
    """Whether the C sampler picks numpy's actions on probe logits (another libm or a numpy with
    its own exp would not: then numpy samples)."""
    if library() is None:
        return False
    rng = np.random.default_rng(0)
    scale = np.array([1e-3, 1.0, 10.0, 100.0, 1e4], np.float32).repeat(1000)[:, None]
    logits = (rng.standard_normal((len(scale), 6)) * scale).astype(np.float32)
    logits[:100] = np.round(logits[:100])  # ties
    logits[100, 2] = -np.inf
    logits[101, 3] = np.nan
    logits[102] = 0.0
    u = rng.random(len(logits))
    for shape in ((len(logits), 6), (len(logits) * 6 // 5, 5), (len(logits) * 2, 3)):
        x = logits.reshape(shape)
        draws = np.resize(u, len(x))
        with np.errstate(invalid="ignore"):
            numpys = sample_softmax_numpy(x, draws)
        if not np.array_equal(_sample_c(x, draws), numpys):
            return False
    return True


def status() -> str:
    """'c' where the kernel can run, else 'torch' and why (it still checks each net)."""
    if _torch_tanh() is None:
        return "torch (this torch has no MKL vmsTanh)"
    return native.status(SOURCE, "torch")


class FrozenMLP:
    """A frozen torch MLP played from a copy of its weights.

    Args:
        module: ``Sequential`` of Linear layers with one kind of activation (Tanh or ReLU)
            between them, ending in a Linear layer.
        codes: whether inputs are uint8 (observations, mostly zeros) rather than float32.
    """

    def __init__(self, module: nn.Sequential, codes: bool = False) -> None:
        self.module = module
        self.codes = codes
        self.in_c = False
        layers = list(module)
        linear = layers[0::2]
        kinds = {type(m) for m in layers[1::2]}
        if (
            library() is None
            or _torch_tanh() is None
            or not all(isinstance(m, nn.Linear) for m in linear)
            or len(kinds) > 1
            or not kinds <= set(_ACTIVATIONS)
        ):
            return
        self.sizes = [linear[0].in_features, *(m.out_features for m in linear)]
        weights = []
        for m in linear:
            w = m.weight.detach().numpy()
            wide = m.out_features >= 16 and m.out_features % 8 == 0
            weights.append(np.ascontiguousarray(w.T if wide else w, np.float32))
        self._keep = (weights, [np.ascontiguousarray(m.bias.detach().numpy()) for m in linear])
        self._net = _Mlp(
            n_layers=len(linear),
            sizes=(c_int * len(self.sizes))(*self.sizes),
            w=(c_void_p * len(linear))(*(a.ctypes.data for a in self._keep[0])),
            b=(c_void_p * len(linear))(*(a.ctypes.data for a in self._keep[1])),
            relu=_ACTIVATIONS[kinds.pop()] if kinds else 0,
            tanh=_torch_tanh(),
            tanh_mode=_TANH_MODE,
        )
        self._scratch = np.empty(0, np.float32)
        self.in_c = True
        # An evaluation builds each partner more than once (checked up front, then per layout
        # played): the same weights get the same verdict, so probe them once per process.
        key = self._fingerprint()
        if key not in _VERDICTS:
            _VERDICTS[key] = self._agrees_with_torch()
        self.in_c = _VERDICTS[key]

    def _fingerprint(self) -> str:
        """A digest of everything the probe's verdict depends on in this process: the weights'
        bits, the layer sizes, the activation and the kind of input."""
        digest = hashlib.sha256(f"{self.codes} {self._net.relu} {self.sizes}".encode())
        for array in (*self._keep[0], *self._keep[1]):
            digest.update(array.tobytes())
        return digest.hexdigest()

    def _agrees_with_torch(self) -> bool:
        rng = np.random.default_rng(0)
        # several batch sizes, since a BLAS may block its sums by the number of rows
        for rows in (MIN_ROWS, 67, 200, 1024):
            shape = (rows, self.sizes[0])
            if self.codes:
                x = rng.integers(1, 21, shape).astype(np.uint8) * (rng.random(shape) < 0.1)
            else:
                x = rng.standard_normal(shape).astype(np.float32)
            try:
                mine = self._c(x)
            except RuntimeError:
                return False
            if not np.array_equal(mine.view(np.uint32), self._torch(x).view(np.uint32)):
                return False
        return True

    def _torch(self, x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self.module(torch.from_numpy(x).float()).numpy()

    def _c(self, x: np.ndarray) -> np.ndarray:
        n = x.shape[0]
        out = np.empty((n, self.sizes[-1]), np.float32)
        need = 2 * n * max(self.sizes[1:-1], default=1)
        if self._scratch.size < need:
            self._scratch = np.empty(need, np.float32)
        x = np.ascontiguousarray(x, np.uint8 if self.codes else np.float32)
        floats, codes = (None, x) if self.codes else (x, None)
        code = library().mlp_forward(
            self._net,
            n,
            None if floats is None else native.pointer(floats),
            None if codes is None else native.pointer(codes),
            native.pointer(out),
            native.pointer(self._scratch),
        )
        if code != 0:
            raise RuntimeError(f"{SOURCE.name}: no kernel for layer sizes {self.sizes}")
        return out

    def __reduce__(self):
        # Rebuilt from the torch module where unpickled (a trainer's resume state holds its BC
        # partner): the C structures point into this process's memory.
        return (FrozenMLP, (self.module, self.codes))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(B, inputs) uint8 codes or float32 -> (B, outputs) float32, torch's bits."""
        x = x.reshape(x.shape[0], -1)
        if self.in_c and x.shape[0] >= MIN_ROWS:
            return self._c(x)
        return self._torch(x)
