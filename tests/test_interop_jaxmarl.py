"""`ahtbench import jaxmarl`: JaxMARL IPPO-FF params become an ahtbench checkpoint (no jax needed).

The checked-in fixture is flax msgpack written by tests/fixtures/jaxmarl_params.py; the same
conversion against JaxMARL's and flax's own code is tests/test_parity_jaxmarl_import.py.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from ahtbench.cli import main
from ahtbench.nets import load_policy
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import LAYOUTS, get_layout
from ahtbench.overcooked.observe import observe
from tests.fixtures.jaxmarl_params import (
    FIXTURE,
    FIXTURE_HIDDEN,
    FIXTURE_LAYOUT,
    actor_logits,
    flax_msgpack,
    params_tree,
    write_fixture,
)

pytest.importorskip("msgpack", reason="flax msgpack needs the jaxmarl extra (msgpack)")


def observations(layout: str, n: int, seed: int = 0) -> np.ndarray:
    """(n, H, W, 26) uint8 observations of both seats from games of random play."""
    lay = get_layout(layout)
    rng = np.random.default_rng(seed)
    games = 8
    state = engine.reset(lay, games, seed)
    seen = []
    while sum(len(o) for o in seen) < n:
        obs = observe(state)
        seen += [obs[0].copy(), obs[1].copy()]
        state, *_ = engine.step(state, rng.integers(0, 6, size=(games, 2)))
    return np.concatenate(seen)[:n]


def _import(tmp_path, params, layout=FIXTURE_LAYOUT, *extra):
    out = tmp_path / "imported.pt"
    code = main(["import", "jaxmarl", str(params), "--layout", layout, "--out", str(out), *extra])
    return code, out


def _logits(checkpoint, obs) -> np.ndarray:
    model, _ = load_policy(checkpoint)
    with torch.no_grad():
        return model.logits(obs).numpy()


def test_fixture_is_what_its_script_writes(tmp_path):
    assert write_fixture(tmp_path / "again.msgpack").read_bytes() == FIXTURE.read_bytes()


def test_imported_logits_equal_the_params_actor(tmp_path):
    code, out = _import(tmp_path, FIXTURE)
    assert code == 0
    obs = observations(FIXTURE_LAYOUT, 1000)
    expected = actor_logits(params_tree(FIXTURE_LAYOUT), obs)
    np.testing.assert_allclose(_logits(out, obs), expected, atol=1e-5, rtol=0)


def test_import_reads_the_layer_widths_from_the_params(tmp_path):
    _, out = _import(tmp_path, FIXTURE)
    manifest = load_policy(out)[1]
    assert manifest.config.hidden == FIXTURE_HIDDEN
    assert manifest.config.activation == "tanh"
    assert manifest.trainer == "jaxmarl-ippo-ff" and manifest.format == "ahtbench-policy-v1"


def test_imported_checkpoint_plays_in_the_sandbox(tmp_path, capsys):
    _, out = _import(tmp_path, FIXTURE)
    assert main(["play", "--agents", f"{out},random"]) == 0
    assert "scored" in capsys.readouterr().out


@pytest.mark.parametrize("fmt", ["npz", "pickle"])
def test_npz_and_pickle_trees_import_like_msgpack(tmp_path, fmt):
    tree = params_tree(FIXTURE_LAYOUT)
    path = tmp_path / f"params.{fmt}"
    if fmt == "npz":
        flat = {
            f"params/{k}/{n}": v for k, layer in tree["params"].items() for n, v in layer.items()
        }
        np.savez(path, **flat)
    else:
        path.write_bytes(pickle.dumps(tree))
    _, out = _import(tmp_path, path)
    obs = observations(FIXTURE_LAYOUT, 200)
    np.testing.assert_allclose(_logits(out, obs), actor_logits(tree, obs), atol=1e-5, rtol=0)


def test_import_accepts_jaxmarl_layout_names_and_relu(tmp_path):
    tree = params_tree("asymmetric_advantages", hidden=(5, 7))
    path = tmp_path / "asymm.msgpack"
    path.write_bytes(flax_msgpack(tree))
    code, out = _import(tmp_path, path, "asymm_advantages", "--activation", "relu")
    assert code == 0
    assert load_policy(out)[1].layout == "asymmetric_advantages"
    obs = observations("asymmetric_advantages", 200)
    expected = actor_logits(tree, obs, activation="relu")
    np.testing.assert_allclose(_logits(out, obs), expected, atol=1e-5, rtol=0)


def test_import_accepts_a_tree_without_the_params_wrapper_or_the_critic(tmp_path):
    tree = params_tree(FIXTURE_LAYOUT)
    actor_only = {k: tree["params"][k] for k in ("Dense_0", "Dense_1", "Dense_2")}
    path = tmp_path / "actor.msgpack"
    path.write_bytes(flax_msgpack(actor_only))
    _, out = _import(tmp_path, path)
    obs = observations(FIXTURE_LAYOUT, 100)
    np.testing.assert_allclose(_logits(out, obs), actor_logits(tree, obs), atol=1e-5, rtol=0)


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    return err


def test_malformed_params_file_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "broken.msgpack"
    path.write_bytes(FIXTURE.read_bytes()[:5000])
    code, out = _import(tmp_path, path)
    assert code == 2 and not out.exists()
    assert "broken.msgpack" in _one_line_error(capsys)


def test_wrong_layout_exits_2_naming_the_layer_and_the_layout_that_fits(tmp_path, capsys):
    code, _ = _import(tmp_path, FIXTURE, "counter_circuit")
    assert code == 2
    err = _one_line_error(capsys)
    assert "Dense_0 takes 520 inputs" in err and "--layout cramped_room" in err


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        (lambda layers: layers.pop("Dense_1"), "no layer Dense_1"),
        (lambda layers: layers["Dense_2"].update(bias=np.zeros(5, np.float32)), "Dense_2 bias"),
        (lambda layers: layers["Dense_1"].update(kernel=np.zeros((9, 4), np.float32)), "Dense_1"),
        (lambda layers: layers.clear(), "no layer Dense_0"),
        (
            lambda layers: layers["Dense_0"].update(kernel=np.zeros((3, 520, 8), np.float32)),
            "the params of 3 seeds",
        ),
    ],
)
def test_mismatched_tree_exits_2_naming_the_layer(tmp_path, capsys, damage, named):
    tree = params_tree(FIXTURE_LAYOUT)
    damage(tree["params"])
    path = tmp_path / "damaged.msgpack"
    path.write_bytes(flax_msgpack(tree))
    code, _ = _import(tmp_path, path)
    assert code == 2
    assert named in _one_line_error(capsys)


def test_pickle_that_would_run_code_is_refused(tmp_path, capsys):
    class Payload:
        def __reduce__(self):
            return (print, ("ran",))

    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"params": Payload()}))
    code, _ = _import(tmp_path, path)
    assert code == 2
    out = capsys.readouterr()
    assert "ran" not in out.out and "builtins.print" in out.err


def test_every_classic_layout_names_its_input_size():
    from ahtbench.interop.jaxmarl import layout_for_inputs

    for name, lay in LAYOUTS.items():
        assert name in layout_for_inputs(lay.height * lay.width * 26)


def test_serve_offers_an_imported_checkpoint(tmp_path):
    from ahtbench.web.players import resolve_agent

    _, out = _import(tmp_path, FIXTURE)
    spec = resolve_agent(str(out), "test")
    assert spec.record.kind == "checkpoint" and spec.plays(FIXTURE_LAYOUT)


def test_without_msgpack_one_line_names_the_extra(tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "msgpack", None)  # import msgpack now raises ImportError
    code, _ = _import(tmp_path, FIXTURE)
    assert code == 2
    assert "pip install 'ahtbench[jaxmarl]'" in _one_line_error(capsys)
