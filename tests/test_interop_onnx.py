"""ONNX models as submissions, and `ahtbench export onnx` (the `onnx` extra)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime", reason="needs the onnx extra: pip install -e '.[onnx]'")
onnx = pytest.importorskip("onnx", reason="needs the onnx extra: pip install -e '.[onnx]'")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from ahtbench.cli import main  # noqa: E402
from ahtbench.interop.onnx_agent import OnnxAgent, inspect_onnx  # noqa: E402
from ahtbench.interop.onnx_export import export_onnx  # noqa: E402
from ahtbench.nets import PolicyAgent, load_policy  # noqa: E402
from ahtbench.submission import inspect_submission  # noqa: E402
from tests.test_interop_jaxmarl import observations  # noqa: E402

BUNDLED = Path(__file__).resolve().parents[1] / "agents" / "examples" / "checkpoints"
REFERENCE = Path(__file__).resolve().parents[1] / "agents" / "reference"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "cramped_room.onnx"
    return export_onnx(BUNDLED / "cramped_room.pt", out)


def test_exported_logits_equal_torch(exported):
    obs = observations("cramped_room", 1000)
    model, _ = load_policy(BUNDLED / "cramped_room.pt")
    with torch.no_grad():
        expected = model.logits(obs).numpy()
    agent = OnnxAgent(exported, "cramped_room")
    (ours,) = agent.session.run(None, {"obs": obs})
    np.testing.assert_allclose(ours, expected, atol=1e-5, rtol=0)


def test_exported_agent_samples_the_actions_of_the_checkpoint(exported):
    obs = observations("cramped_room", 400)
    torch_agent = PolicyAgent.from_checkpoint(BUNDLED / "cramped_room.pt")
    onnx_agent = OnnxAgent(exported, "cramped_room")
    torch_agent.reset(len(obs), 7)
    onnx_agent.reset(len(obs), 7)
    np.testing.assert_array_equal(onnx_agent.act(obs), torch_agent.act(obs))


def test_export_writes_the_same_bytes_twice(exported, tmp_path):
    again = export_onnx(BUNDLED / "cramped_room.pt", tmp_path / "again.onnx")
    assert again.read_bytes() == exported.read_bytes()


def test_exported_model_names_its_layout(exported):
    submission = inspect_submission(exported)
    assert submission.kind == "onnx" and submission.layouts == ("cramped_room",)


def test_evaluating_the_onnx_gives_the_numbers_of_the_pt(exported, tmp_path):
    """The acceptance check: cramped_room, 20 episodes, every held-out partner."""
    summaries = []
    for path in (BUNDLED / "cramped_room.pt", exported):
        out = tmp_path / f"{path.suffix[1:]}.json"
        args = ["evaluate", str(path), "--episodes", "20", "--db", str(tmp_path / "r.sqlite")]
        assert main([*args, "--json", str(out)]) == 0
        summary = json.loads(out.read_text())
        assert summary.pop("submission")["kind"] == {".pt": "checkpoint"}.get(path.suffix, "onnx")
        summaries.append(summary)
    assert summaries[0]["layouts"] == ["cramped_room"] and summaries[0]["episodes_per_seat"] == 20
    assert summaries[0] == summaries[1]


def _model(path, inputs, outputs, nodes, initializers=(), meta=None) -> Path:
    graph = helper.make_graph(nodes, "test", inputs, outputs, list(initializers))
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 8
    if meta:
        helper.set_model_props(model, meta)
    onnx.save(model, str(path))
    return path


def _channel_logits(path, meta=None, out_type=TensorProto.FLOAT) -> Path:
    """Any layout: logits = the mean over the kitchen of channels 0..5 (symbolic H and W)."""
    nodes = [
        helper.make_node("Cast", ["obs"], ["x"], to=TensorProto.FLOAT),
        helper.make_node("ReduceMean", ["x", "axes"], ["m"], keepdims=0),
        helper.make_node("Slice", ["m", "start", "stop", "axis"], ["logits"]),
    ]
    inits = [
        numpy_helper.from_array(np.array([1, 2], np.int64), "axes"),
        numpy_helper.from_array(np.array([0], np.int64), "start"),
        numpy_helper.from_array(np.array([6], np.int64), "stop"),
        numpy_helper.from_array(np.array([1], np.int64), "axis"),
    ]
    return _model(
        path,
        [helper.make_tensor_value_info("obs", TensorProto.UINT8, ["B", "H", "W", 26])],
        [helper.make_tensor_value_info("logits", out_type, ["B", 6])],
        nodes,
        inits,
        meta,
    )


def test_a_model_of_any_size_plays_every_layout(tmp_path):
    submission = inspect_submission(_channel_logits(tmp_path / "any.onnx"))
    assert submission.layouts is None
    for layout in ("cramped_room", "counter_circuit"):
        agent = OnnxAgent(submission.path, layout)
        agent.reset(16, 0)
        actions = agent.act(observations(layout, 16))
        assert actions.shape == (16,) and actions.dtype == np.int64


def test_deterministic_metadata_takes_the_argmax(tmp_path):
    path = _channel_logits(tmp_path / "greedy.onnx", meta={"deterministic": "true"})
    obs = observations("cramped_room", 64)
    expected = obs[..., :6].astype(np.float32).mean(axis=(1, 2)).argmax(axis=1)
    agent = OnnxAgent(path, "cramped_room")
    for seed in (0, 1):
        agent.reset(len(obs), seed)
        np.testing.assert_array_equal(agent.act(obs), expected)


def test_a_model_that_returns_actions_is_played_as_is(tmp_path, capsys):
    nodes = [
        helper.make_node("Cast", ["obs"], ["x"], to=TensorProto.FLOAT),
        helper.make_node("ReduceSum", ["x", "axes"], ["s"], keepdims=0),
        helper.make_node("Slice", ["s", "start", "stop", "axis"], ["first6"]),
        helper.make_node("ArgMax", ["first6"], ["action"], axis=1, keepdims=0),
    ]
    inits = [
        numpy_helper.from_array(np.array([1, 2], np.int64), "axes"),
        numpy_helper.from_array(np.array([0], np.int64), "start"),
        numpy_helper.from_array(np.array([6], np.int64), "stop"),
        numpy_helper.from_array(np.array([1], np.int64), "axis"),
    ]
    path = _model(
        tmp_path / "actions.onnx",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["B", 4, 5, 26])],
        [helper.make_tensor_value_info("action", TensorProto.INT64, ["B"])],
        nodes,
        inits,
    )
    assert inspect_submission(path).layouts == ("cramped_room",)
    assert main(["play", "--agents", f"{path},random"]) == 0
    assert "scored" in capsys.readouterr().out


def _one_line_exit_2(capsys, args) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    return err


def test_wrong_input_shape_exits_2_naming_the_input(tmp_path, capsys):
    path = _model(
        tmp_path / "flat.onnx",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["B", 520])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["B", 6])],
        [helper.make_node("Slice", ["x", "start", "stop", "axis"], ["y"])],
        [
            numpy_helper.from_array(np.array([0], np.int64), "start"),
            numpy_helper.from_array(np.array([6], np.int64), "stop"),
            numpy_helper.from_array(np.array([1], np.int64), "axis"),
        ],
    )
    err = _one_line_exit_2(capsys, ["evaluate", str(path), "--db", str(tmp_path / "r.sqlite")])
    assert "input 'x' is float (?, 520)" in err and "expected one input (B, H, W, 26)" in err


def test_wrong_output_shape_exits_2_naming_the_output(tmp_path, capsys):
    path = _model(
        tmp_path / "five.onnx",
        [helper.make_tensor_value_info("obs", TensorProto.UINT8, ["B", 4, 5, 26])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["B", 5])],
        [helper.make_node("Cast", ["obs"], ["y"], to=TensorProto.FLOAT)],
    )
    err = _one_line_exit_2(capsys, ["play", "--agents", f"{path},random"])
    assert "output 'y' is float (?, 5)" in err and "expected (B, 6) float logits" in err


def test_a_model_for_another_layout_exits_2(exported, capsys):
    err = _one_line_exit_2(
        capsys, ["play", "--layout", "coord_ring", "--agents", f"{exported},idle"]
    )
    assert "cramped_room" in err


def test_a_file_that_is_not_onnx_exits_2(tmp_path, capsys):
    path = tmp_path / "junk.onnx"
    path.write_bytes(b"\x00\xff not a model")
    err = _one_line_exit_2(capsys, ["play", "--agents", f"{path},random"])
    assert "junk.onnx is not a readable ONNX model" in err


def test_export_of_a_missing_checkpoint_exits_2(tmp_path, capsys):
    err = _one_line_exit_2(
        capsys, ["export", "onnx", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x.onnx")]
    )
    assert "none.pt" in err


def test_inspect_reads_the_contract_of_the_export(exported):
    contract = inspect_onnx(exported)
    assert (contract.input_name, contract.output_name) == ("obs", "logits")
    assert contract.input_dtype is np.uint8 and contract.returns_logits
    assert not contract.deterministic and (contract.height, contract.width) == (4, 5)


def test_serve_offers_an_onnx_model_on_its_layout(exported):
    from ahtbench.web.players import resolve_agent

    spec = resolve_agent(f"exported={exported}", "test")
    assert spec.name == "exported" and spec.record.kind == "onnx"
    assert spec.plays("cramped_room") and not spec.plays("counter_circuit")


def test_without_the_onnx_extra_one_line_names_it(exported, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "onnx", None)  # import onnx now raises ImportError
    err = _one_line_exit_2(capsys, ["evaluate", str(exported)])
    assert "pip install 'ahtbench[onnx]'" in err


@pytest.mark.parametrize("layout", sorted(p.name for p in REFERENCE.iterdir() if p.is_dir()))
def test_every_bundled_entry_exports_with_its_logits(tmp_path, layout):
    """Seed 0 of each reference entry (its other seeds are the same network)."""
    checkpoints = sorted(p for p in (REFERENCE / layout).glob("*.pt") if "-seed" not in p.stem)
    assert checkpoints
    obs = observations(layout, 64)
    for checkpoint in checkpoints:
        model, _ = load_policy(checkpoint)
        with torch.no_grad():
            expected = model.logits(obs).numpy()
        exported = export_onnx(checkpoint, tmp_path / f"{checkpoint.stem}.onnx")
        (ours,) = OnnxAgent(exported, layout).session.run(None, {"obs": obs})
        np.testing.assert_allclose(ours, expected, atol=1e-5, rtol=0, err_msg=checkpoint.name)
