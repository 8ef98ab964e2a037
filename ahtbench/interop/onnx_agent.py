"""An ONNX model as a submission: its contract, checked without running it, and the `Agent`
that plays it with onnxruntime inside the evaluator's sandbox.

The contract (the docs page "Bring your agent" says the same):

* one input of shape (B, H, W, 26), uint8 or float32: the observation as `ahtbench.agent`
  documents it (B and, for a model of any layout, H and W may be symbolic);
* its first output either (B, 6) float logits, sampled like a checkpoint's (or their argmax
  when the model's metadata says ``deterministic`` = ``true``), or (B,) int32/int64 actions;
* optional metadata ``ahtbench_layout``: the one layout it plays (written by
  `ahtbench export onnx`); otherwise it plays every classic layout its H and W fit;
* weights inside the file (no external data files), so the .onnx is all it needs.

Both parts need the ``onnx`` extra (onnx to read the contract, onnxruntime to play).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahtbench.errors import UserError
from ahtbench.overcooked.engine import N_ACTIONS
from ahtbench.overcooked.layouts import LAYOUTS, get_layout
from ahtbench.overcooked.observe import N_CHANNELS, observation_shape

EXTRA_HINT = "pip install 'ahtbench[onnx]'"
LAYOUT_KEY = "ahtbench_layout"
DETERMINISTIC_KEY = "deterministic"
TRUE_WORDS = ("true", "1", "yes")


class OnnxContractError(UserError):
    """An ONNX file that does not follow the contract: names the input or output expected."""


@dataclass(frozen=True)
class OnnxContract:
    """What `inspect_onnx` read from a model.

    Attributes:
        input_name: the observation input.
        input_dtype: np.uint8 or np.float32.
        height, width: the input's fixed H and W, or None where symbolic.
        output_name: the first output.
        returns_logits: True for (B, 6) logits, False for (B,) actions.
        deterministic: the metadata asks for the logits' argmax.
        layout: the metadata's ``ahtbench_layout``, or None.
    """

    input_name: str
    input_dtype: type
    height: int | None
    width: int | None
    output_name: str
    returns_logits: bool
    deterministic: bool
    layout: str | None

    def layouts(self) -> tuple[str, ...] | None:
        """The classic layouts it can play, or None for any (H and W both symbolic)."""
        if self.layout:
            return (self.layout,)
        if self.height is None and self.width is None:
            return None
        return tuple(
            name
            for name, lay in LAYOUTS.items()
            if self.height in (None, lay.height) and self.width in (None, lay.width)
        )

    def check_layout(self, layout: str, name: str) -> None:
        lay = get_layout(layout)
        h, w, _ = observation_shape(lay)
        if self.height not in (None, h) or self.width not in (None, w):
            raise OnnxContractError(
                f"ONNX model {name}: input {self.input_name!r} takes (B, {self.height}, "
                f"{self.width}, {N_CHANNELS}); layout {lay.name} gives (B, {h}, {w}, {N_CHANNELS})"
            )


def _import(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise UserError(f"ONNX models need the onnx extra ({module}): {EXTRA_HINT}") from None


def _dims(value_info) -> list[int | None] | None:
    """The declared shape (None for a symbolic dim), or None when no shape is declared."""
    t = value_info.type.tensor_type
    if not t.HasField("shape"):
        return None
    return [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]


def _shape_text(dims: list[int | None] | None) -> str:
    if dims is None:
        return "no declared shape"
    return "(" + ", ".join("?" if d is None else str(d) for d in dims) + ")"


def inspect_onnx(path: str | Path) -> OnnxContract:
    """Read and check an ONNX model's contract without running it (protobuf parsing only).

    Raises:
        OnnxContractError: not an ONNX file, external data, or an input or output off contract.
        UserError: the onnx extra is not installed.
    """
    onnx = _import("onnx")
    p = Path(path)
    name = p.name
    try:
        model = onnx.load(str(p), load_external_data=False)
    except Exception as err:  # noqa: BLE001 -- protobuf raises DecodeError, others OSError
        raise OnnxContractError(f"{name} is not a readable ONNX model ({err})") from None
    graph = model.graph
    if any(t.data_location == onnx.TensorProto.EXTERNAL for t in graph.initializer):
        raise OnnxContractError(
            f"ONNX model {name} keeps its weights in external data files; save it as one file "
            "(onnx.save(model, path, save_as_external_data=False))"
        )
    elem = onnx.TensorProto
    initializers = {t.name for t in graph.initializer}
    inputs = [i for i in graph.input if i.name not in initializers]
    expected_in = f"one input (B, H, W, {N_CHANNELS}) uint8 or float32"
    if len(inputs) != 1:
        raise OnnxContractError(
            f"ONNX model {name} has {len(inputs)} inputs; expected {expected_in}"
        )
    (obs,) = inputs
    dims = _dims(obs)
    dtypes = {elem.UINT8: np.uint8, elem.FLOAT: np.float32}
    in_type = obs.type.tensor_type.elem_type
    if in_type not in dtypes or dims is None or len(dims) != 4 or dims[3] not in (None, N_CHANNELS):
        raise OnnxContractError(
            f"ONNX model {name}: input {obs.name!r} is {elem.DataType.Name(in_type).lower()} "
            f"{_shape_text(dims)}; expected {expected_in}"
        )
    if not graph.output:
        raise OnnxContractError(
            f"ONNX model {name} has no output; expected (B, {N_ACTIONS}) logits"
        )
    out = graph.output[0]
    out_dims = _dims(out)
    out_type = out.type.tensor_type.elem_type
    logits = out_type in (elem.FLOAT, elem.DOUBLE, elem.FLOAT16) and (
        out_dims is not None and len(out_dims) == 2 and out_dims[1] == N_ACTIONS
    )
    actions = out_type in (elem.INT64, elem.INT32) and out_dims is not None and len(out_dims) == 1
    if not (logits or actions):
        raise OnnxContractError(
            f"ONNX model {name}: output {out.name!r} is {elem.DataType.Name(out_type).lower()} "
            f"{_shape_text(out_dims)}; expected (B, {N_ACTIONS}) float logits or (B,) int actions"
        )
    meta = {p.key: p.value for p in model.metadata_props}
    layout = meta.get(LAYOUT_KEY)
    if layout is not None:
        try:
            layout = get_layout(layout).name
        except UserError:
            raise OnnxContractError(
                f"ONNX model {name}: metadata {LAYOUT_KEY} names an unknown layout {layout!r}"
            ) from None
    contract = OnnxContract(
        input_name=obs.name,
        input_dtype=dtypes[in_type],
        height=dims[1],
        width=dims[2],
        output_name=out.name,
        returns_logits=logits,
        deterministic=meta.get(DETERMINISTIC_KEY, "").strip().lower() in TRUE_WORDS,
        layout=layout,
    )
    if layout is not None:
        contract.check_layout(layout, name)
    elif contract.layouts() == ():
        raise OnnxContractError(
            f"ONNX model {name}: input {obs.name!r} {_shape_text(dims)} fits no classic layout "
            f"({', '.join(f'{lay.height}x{lay.width} {n}' for n, lay in LAYOUTS.items())})"
        )
    return contract


class OnnxAgent:
    """Plays an ONNX model on one layout with onnxruntime (one thread: the evaluator's rule).

    Logits are sampled with `ahtbench.nets.sample_actions` from a Generator seeded by `reset`,
    exactly as a checkpoint's `PolicyAgent` does.
    """

    def __init__(self, path: str | Path, layout: str, contract: OnnxContract | None = None):
        ort = _import("onnxruntime")
        self.path = Path(path)
        self.contract = contract or inspect_onnx(self.path)
        self.contract.check_layout(layout, self.path.name)
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # errors only: warnings would count against the output
        try:
            self.session = ort.InferenceSession(
                str(self.path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as err:  # noqa: BLE001 -- onnxruntime's own exception types
            reason = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise OnnxContractError(
                f"ONNX model {self.path.name}: onnxruntime cannot load it ({reason})"
            ) from None
        self._rng = np.random.default_rng(0)

    def reset(self, n_games: int, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        from ahtbench.nets import sample_actions

        c = self.contract
        x = np.ascontiguousarray(obs, dtype=c.input_dtype)
        (out,) = self.session.run([c.output_name], {c.input_name: x})
        n = len(obs)
        if not c.returns_logits:
            if out.shape != (n,):
                raise ValueError(f"output {c.output_name!r} has shape {out.shape}; expected ({n},)")
            return out.astype(np.int64)
        if out.shape != (n, N_ACTIONS):
            raise ValueError(
                f"output {c.output_name!r} has shape {out.shape}; expected ({n}, {N_ACTIONS})"
            )
        return out.argmax(axis=1) if c.deterministic else sample_actions(out, self._rng)
