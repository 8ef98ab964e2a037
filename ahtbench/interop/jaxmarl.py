"""JaxMARL's IPPO-FF `ActorCritic` params -> an ahtbench policy checkpoint (`ahtbench.nets`).

JaxMARL's baseline (``baselines/IPPO/ippo_ff_overcooked.py``) builds its network with
``nn.compact``, so flax names the Dense layers in call order: the actor first (``Dense_0`` ...
up to the layer with 6 outputs), then the critic (up to the layer with 1 output). A Dense layer
is ``x @ kernel + bias`` with ``kernel`` of shape (inputs, outputs); torch's ``nn.Linear`` keeps
the transpose. Both flatten the (H, W, 26) observation row-major before the first layer, and
ahtbench's observation is JaxMARL's array for array (the parity tests check it), so the kernels
need no reordering.

The layer widths come from the kernels' shapes. The activation is not in the weights: it is read
from the file where the file records one (a top-level ``activation``, or JaxMARL's
``config["ACTIVATION"]``), else taken from the caller (JaxMARL's default is tanh).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ahtbench.errors import UserError
from ahtbench.hashing import sha256_file
from ahtbench.interop.params_files import read_params_file
from ahtbench.nets import ACTIVATIONS, ActorCritic, Manifest, PolicyConfig, save_policy
from ahtbench.overcooked.engine import N_ACTIONS
from ahtbench.overcooked.layouts import LAYOUTS, get_layout
from ahtbench.overcooked.observe import observation_shape

TRAINER = "jaxmarl-ippo-ff"
DEFAULT_ACTIVATION = "tanh"  # JaxMARL's ippo_ff_overcooked config
MAX_LAYERS = 32


class JaxMarlParamsError(UserError):
    """A params tree that is not JaxMARL's IPPO-FF ActorCritic for the chosen layout."""


@dataclass(frozen=True)
class ActorParams:
    """The actor's layers read from a params tree.

    Attributes:
        kernels: (inputs, outputs) float32 arrays, first layer first.
        biases: (outputs,) float32 arrays.
        critic_layers: how many Dense layers followed the actor (dropped).
        activation: recorded in the file, or None.
    """

    kernels: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    critic_layers: int
    activation: str | None

    @property
    def n_inputs(self) -> int:
        return int(self.kernels[0].shape[0])

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(int(k.shape[1]) for k in self.kernels[:-1])


def find_dense_layers(tree: dict, name: str) -> dict:
    """The dict holding ``Dense_0``: the tree itself, or under its ``params`` keys (flax wraps
    a module's variables in ``{"params": ...}``, and a saved TrainState wraps them again)."""
    node = tree
    for _ in range(MAX_LAYERS):
        if "Dense_0" in node:
            return node
        inner = node.get("params")
        if not isinstance(inner, dict):
            break
        node = inner
    keys = ", ".join(sorted(map(str, node))[:8]) or "none"
    raise JaxMarlParamsError(
        f"params file {name} has no layer Dense_0 (keys there: {keys}); expected the params of "
        "JaxMARL's IPPO-FF ActorCritic, e.g. flax.serialization.to_bytes(train_state.params)"
    )


def read_actor(tree: dict, name: str) -> ActorParams:
    """The actor's Dense layers of a JaxMARL IPPO-FF params tree, shapes checked.

    Raises:
        JaxMarlParamsError: a missing layer, kernel or bias, or one of the wrong shape.
    """
    layers = find_dense_layers(tree, name)
    kernels, biases = [], []
    for i in range(MAX_LAYERS):
        layer_name = f"Dense_{i}"
        layer = layers.get(layer_name)
        if not isinstance(layer, dict):
            raise JaxMarlParamsError(
                f"params file {name} has no layer {layer_name}; the actor's layers end with one "
                f"of {N_ACTIONS} outputs (found {i} before it)"
            )
        kernel, bias = layer.get("kernel"), layer.get("bias")
        if isinstance(kernel, np.ndarray) and kernel.ndim == 3:
            raise JaxMarlParamsError(
                f"params file {name}: layer {layer_name} kernel has shape {kernel.shape}, the "
                f"params of {kernel.shape[0]} seeds trained together (jax.vmap); save one: "
                "jax.tree_util.tree_map(lambda x: x[0], params)"
            )
        if not isinstance(kernel, np.ndarray) or kernel.ndim != 2:
            raise JaxMarlParamsError(
                f"params file {name}: layer {layer_name} needs a 2-D kernel (inputs, outputs); "
                f"got {_describe(kernel)}"
            )
        n_in, n_out = kernel.shape
        if kernels and n_in != kernels[-1].shape[1]:
            raise JaxMarlParamsError(
                f"params file {name}: layer {layer_name} kernel has shape {kernel.shape}; "
                f"expected ({kernels[-1].shape[1]}, ...) after the previous layer's outputs"
            )
        if not isinstance(bias, np.ndarray) or bias.shape != (n_out,):
            raise JaxMarlParamsError(
                f"params file {name}: layer {layer_name} bias has shape {_describe(bias)}; "
                f"expected ({n_out},)"
            )
        kernels.append(np.asarray(kernel, np.float32))
        biases.append(np.asarray(bias, np.float32))
        if n_out == N_ACTIONS:
            break
    else:
        raise JaxMarlParamsError(
            f"params file {name}: no Dense layer with {N_ACTIONS} outputs among the first "
            f"{MAX_LAYERS}; not an Overcooked actor"
        )
    critic = 0
    while f"Dense_{len(kernels) + critic}" in layers:
        critic += 1
    return ActorParams(tuple(kernels), tuple(biases), critic, _recorded_activation(tree))


def _describe(value) -> str:
    if isinstance(value, np.ndarray):
        return str(tuple(value.shape))
    return "none" if value is None else type(value).__name__


def _recorded_activation(tree: dict) -> str | None:
    config = tree.get("config")
    value = tree.get("activation")
    if value is None and isinstance(config, dict):
        value = config.get("ACTIVATION")
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, bytes):
        value = value.decode()
    return value.lower() if isinstance(value, str) else None


def layout_for_inputs(n_inputs: int) -> list[str]:
    """The classic layouts whose flattened observation has `n_inputs` values."""
    return [n for n, lay in LAYOUTS.items() if math.prod(observation_shape(lay)) == n_inputs]


def build_model(actor: ActorParams, layout: str, activation: str | None, name: str) -> ActorCritic:
    """An `ActorCritic` whose actor holds `actor`'s weights; its critic is a fresh
    initialisation (JaxMARL's critic is dropped: evaluation plays the actor alone).

    Raises:
        JaxMarlParamsError: the first layer does not fit `layout`'s observation, or the file's
            activation disagrees with `activation`.
    """
    lay = get_layout(layout)
    shape = observation_shape(lay)
    if actor.n_inputs != math.prod(shape):
        fits = layout_for_inputs(actor.n_inputs)
        hint = f"; pass --layout {' or '.join(fits)}" if fits else ""
        raise JaxMarlParamsError(
            f"params file {name}: layer Dense_0 takes {actor.n_inputs} inputs, but layout "
            f"{lay.name}'s observation {shape} flattens to {math.prod(shape)}{hint}"
        )
    if activation and actor.activation and activation != actor.activation:
        raise JaxMarlParamsError(
            f"params file {name} records activation {actor.activation!r}, not {activation!r}"
        )
    chosen = activation or actor.activation or DEFAULT_ACTIVATION
    if chosen not in ACTIVATIONS:
        raise JaxMarlParamsError(
            f"params file {name} records activation {chosen!r}; ahtbench has "
            f"{', '.join(sorted(ACTIVATIONS))}"
        )
    model = ActorCritic(PolicyConfig(obs_shape=shape, hidden=actor.hidden, activation=chosen))
    linears = [m for m in model.actor if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for linear, kernel, bias in zip(linears, actor.kernels, actor.biases, strict=True):
            linear.weight.copy_(torch.from_numpy(kernel.T.copy()))
            linear.bias.copy_(torch.from_numpy(bias))
    return model.eval()


def import_params(
    params: str | Path,
    layout: str,
    out: str | Path,
    activation: str | None = None,
) -> Manifest:
    """Convert a JaxMARL IPPO-FF params file into checkpoint `out` (NAME.pt + NAME.json).

    Args:
        params: flax msgpack (``flax.serialization.to_bytes``), ``.npz`` or pickle.
        layout: the layout it was trained on (ahtbench's or JaxMARL's name).
        out: the .pt file to write.
        activation: "tanh" or "relu" when the file does not record it (default tanh).

    Raises:
        UserError: an unreadable file, a tree that does not match, a wrong layout, or an `out`
            that does not end in .pt.
    """
    params = Path(params)
    out = Path(out)
    if out.suffix != ".pt":
        raise UserError(f"--out {out} must end in .pt (its manifest {out.stem}.json goes beside)")
    actor = read_actor(read_params_file(params), params.name)
    model = build_model(actor, layout, activation, params.name)
    return save_policy(
        out,
        model,
        layout=layout,
        seed=0,
        steps=0,
        trainer=TRAINER,
        extra={
            "source": params.name,
            "source_sha256": sha256_file(params),
            "critic": f"dropped ({actor.critic_layers} Dense layers); this one is untrained",
            "seed_and_steps": "not recorded in the params file",
        },
    )
