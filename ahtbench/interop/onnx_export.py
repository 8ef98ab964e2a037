"""An ahtbench policy checkpoint written as an ONNX model that follows `onnx_agent`'s contract.

The graph is built node by node with ``onnx.helper`` rather than traced by ``torch.onnx.export``:
torch 2.13's default exporter needs onnxscript, and its legacy TorchScript exporter is
deprecated and bakes traced shapes in. Every ahtbench checkpoint is the same MLP
(`ahtbench.nets.ActorCritic`'s actor), so its graph is short and exact:

    obs (B, H, W, 26) uint8 -> Reshape (B, H*W*26) -> Cast float32
        -> [Gemm (transB) -> Tanh | Relu] per hidden layer -> Gemm -> logits (B, 6) float32

The critic is left out. The same checkpoint always gives the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ahtbench import __version__
from ahtbench.errors import UserError
from ahtbench.interop.onnx_agent import DETERMINISTIC_KEY, EXTRA_HINT, LAYOUT_KEY
from ahtbench.nets import load_policy
from ahtbench.overcooked.engine import N_ACTIONS

OPSET = 17
INPUT, OUTPUT = "obs", "logits"
ACTIVATION_OPS = {"tanh": "Tanh", "relu": "Relu"}


def export_onnx(checkpoint: str | Path, out: str | Path, deterministic: bool = False) -> Path:
    """Write checkpoint NAME.pt (verified by `load_policy`) as the ONNX model `out`.

    Args:
        deterministic: record ``deterministic = true``: players take the logits' argmax instead
            of sampling (a checkpoint evaluated as .pt samples).

    Raises:
        UserError: the onnx extra is missing, `out` does not end in .onnx, or the checkpoint
            does not load.
    """
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError:
        raise UserError(f"ahtbench export onnx needs the onnx extra: {EXTRA_HINT}") from None
    out = Path(out)
    if out.suffix != ".onnx":
        raise UserError(f"--out {out} must end in .onnx")
    model, manifest = load_policy(checkpoint)
    config = model.config
    h, w, c = config.obs_shape
    linears = [m for m in model.actor if isinstance(m, torch.nn.Linear)]
    initializers = [numpy_helper.from_array(np.array([0, -1], np.int64), "flat_shape")]
    nodes = [
        helper.make_node("Reshape", [INPUT, "flat_shape"], ["flat_u8"]),
        helper.make_node("Cast", ["flat_u8"], ["x0"], to=TensorProto.FLOAT),
    ]
    for i, linear in enumerate(linears):
        weight = linear.weight.detach().numpy().astype(np.float32)
        bias = linear.bias.detach().numpy().astype(np.float32)
        initializers += [
            numpy_helper.from_array(weight, f"W{i}"),
            numpy_helper.from_array(bias, f"b{i}"),
        ]
        last = i == len(linears) - 1
        y = OUTPUT if last else f"z{i}"
        nodes.append(helper.make_node("Gemm", [f"x{i}", f"W{i}", f"b{i}"], [y], transB=1))
        if not last:
            nodes.append(helper.make_node(ACTIVATION_OPS[config.activation], [y], [f"x{i + 1}"]))
    graph = helper.make_graph(
        nodes,
        f"ahtbench-{manifest.layout}-actor",
        [helper.make_tensor_value_info(INPUT, TensorProto.UINT8, ["B", h, w, c])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["B", N_ACTIONS])],
        initializers,
    )
    onnx_model = helper.make_model(
        graph,
        producer_name="ahtbench",
        producer_version=__version__,
        opset_imports=[helper.make_opsetid("", OPSET)],
    )
    # the runtime bundled with older onnxruntime wheels reads IR version 8 at least
    onnx_model.ir_version = 8
    helper.set_model_props(
        onnx_model,
        {
            LAYOUT_KEY: manifest.layout,
            DETERMINISTIC_KEY: "true" if deterministic else "false",
            "ahtbench_checkpoint_sha256": manifest.sha256,
            "ahtbench_trainer": manifest.trainer,
        },
    )
    onnx.checker.check_model(onnx_model)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(onnx_model, str(out))
    return out
