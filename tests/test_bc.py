"""Behaviour cloning: features, the BC agent and its anti-stuck rule, bundled checkpoints."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch

from ahtbench import partners
from ahtbench.agent import Agent
from ahtbench.errors import UserError
from ahtbench.humans import data as humandata
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import Action
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.overcooked.observe import observe
from ahtbench.partners import bc as bc_play
from ahtbench.rollout import play
from ahtbench.train import bc

BUNDLED = [(split, layout) for split in bc.KINDS for layout in LAYOUTS]
needs_data = pytest.mark.skipif(
    not humandata.available(), reason="human data not fetched: run `ahtbench data fetch`"
)


def _obs(layout: str, n: int = 3, seed: int = 0) -> np.ndarray:
    return observe(engine.reset(LAYOUTS[layout], n, seed))


def _checkpoint(tmp_path, layout="cramped_room", stay_bias=0.0, kind="hand"):
    """A small untrained checkpoint with its manifest; stay_bias raises STAY's logit."""
    n_features = bc_play.features(_obs(layout)[0], LAYOUTS[layout], kind).shape[1]
    torch.manual_seed(0)
    net = bc_play.make_net(n_features, (8,))
    with torch.no_grad():
        net[-1].bias[Action.STAY] += stay_bias
    path = tmp_path / f"{layout}.pt"
    manifest = {
        "id": f"bc-test/{layout}-v1",
        "layout": layout,
        "n_features": n_features,
        "config": asdict(bc.BCConfig(features=kind, hidden=(8,))),
        "play": asdict(bc_play.PlayConfig()),
        "file_sha256": bc._save(net, path),
    }
    path.with_suffix(".json").write_text(json.dumps(manifest))
    return path


# -- features ------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", sorted(bc_play.FEATURES))
@pytest.mark.parametrize("layout", LAYOUTS)
def test_features_have_one_row_per_game_and_no_nans(layout, kind):
    x = bc_play.features(_obs(layout)[0], LAYOUTS[layout], kind)
    assert x.shape[0] == 3 and np.isfinite(x).all()


@pytest.mark.parametrize("layout", LAYOUTS)
def test_hand_features_have_the_same_width_for_both_seats(layout):
    obs = _obs(layout)
    assert (
        bc_play.hand_features(obs[0], LAYOUTS[layout]).shape
        == bc_play.hand_features(obs[1], LAYOUTS[layout]).shape
    )


def test_hand_features_ignore_the_urgency_channel():
    obs = _obs("cramped_room")[0]
    urgent = obs.copy()
    urgent[..., 25] = 1
    np.testing.assert_array_equal(
        bc_play.hand_features(obs, LAYOUTS["cramped_room"]),
        bc_play.hand_features(urgent, LAYOUTS["cramped_room"]),
    )


def test_grid_features_ignore_the_urgency_channel():
    obs = _obs("cramped_room")[0]
    urgent = obs.copy()
    urgent[..., 25] = 1
    np.testing.assert_array_equal(bc_play.grid_features(obs), bc_play.grid_features(urgent))


def test_validation_split_holds_out_whole_blocks():
    block = np.repeat(np.arange(40), 5)
    val = bc._split(block, bc.BCConfig())
    per_block = [set(val[block == b]) for b in range(40)]
    assert all(len(s) == 1 for s in per_block)


def test_training_is_deterministic_given_the_seed():
    rng = np.random.default_rng(0)
    x = rng.random((300, 6), dtype=np.float32)
    y = (x[:, 0] * 6).astype(np.int64)
    block = np.arange(300) // 10
    config = bc.BCConfig(hidden=(8,), max_epochs=3)
    a, b = bc.train(x, y, block, config), bc.train(x, y, block, config)
    assert all(
        torch.equal(a.net.state_dict()[k], b.net.state_dict()[k]) for k in a.net.state_dict()
    )


# -- the agent -----------------------------------------------------------------------------------


def test_bc_agent_follows_the_agent_protocol(tmp_path):
    assert isinstance(bc_play.BCAgent(_checkpoint(tmp_path)), Agent)


def test_bc_agent_returns_one_valid_action_per_game(tmp_path):
    agent = bc_play.BCAgent(_checkpoint(tmp_path))
    agent.reset(3, 0)
    actions = agent.act(_obs("cramped_room")[0])
    assert actions.shape == (3,) and ((0 <= actions) & (actions < 6)).all()


def test_bc_agent_is_reproducible_given_the_seed(tmp_path):
    agent = bc_play.BCAgent(_checkpoint(tmp_path))
    runs = [play("cramped_room", agent, agent, 2, 5).returns for _ in range(2)]
    np.testing.assert_array_equal(*runs)


def test_anti_stuck_forbids_the_actions_taken_while_stuck(tmp_path):
    agent = bc_play.BCAgent(_checkpoint(tmp_path, stay_bias=50.0), stochastic=False)
    agent.reset(1, 0)
    obs = _obs("cramped_room", 1)[0]
    actions = [int(agent.act(obs)[0]) for _ in range(4)]
    assert actions[:3] == [Action.STAY] * 3 and actions[3] != Action.STAY


def test_without_anti_stuck_an_agent_may_stay_forever(tmp_path):
    agent = bc_play.BCAgent(_checkpoint(tmp_path, stay_bias=50.0), stochastic=False, stuck_steps=0)
    agent.reset(1, 0)
    obs = _obs("cramped_room", 1)[0]
    assert [int(agent.act(obs)[0]) for _ in range(6)] == [Action.STAY] * 6


def test_bc_agent_refuses_a_checkpoint_whose_sha256_differs(tmp_path):
    path = _checkpoint(tmp_path)
    path.write_bytes(path.read_bytes() + b"\0")
    with pytest.raises(UserError, match="sha256"):
        bc_play.BCAgent(path)


def test_bc_agent_refuses_another_layout(tmp_path):
    with pytest.raises(UserError, match="plays cramped_room"):
        bc_play.BCAgent(_checkpoint(tmp_path), layout="counter_circuit")


# -- bundled checkpoints -------------------------------------------------------------------------


@pytest.mark.parametrize(("split", "layout"), BUNDLED)
def test_bundled_checkpoint_matches_its_manifest_sha256(split, layout):
    manifest = json.loads(bc.manifest_path(split, layout).read_text())
    assert humandata.sha256_file(bc.checkpoint_path(split, layout)) == manifest["file_sha256"]


@pytest.mark.parametrize(("split", "layout"), BUNDLED)
def test_bundled_checkpoint_is_under_one_megabyte(split, layout):
    assert bc.checkpoint_path(split, layout).stat().st_size < 1_000_000


@pytest.mark.parametrize(("split", "layout"), BUNDLED)
def test_bundled_manifest_records_the_human_data_sha256(split, layout):
    manifest = json.loads(bc.manifest_path(split, layout).read_text())
    assert manifest["human_data"]["source_sha256"] == humandata.PICKLE_SHA256[split]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_human_proxies_are_held_out(layout):
    manifest = json.loads(bc.manifest_path("test", layout).read_text())
    assert (manifest["id"], manifest["registry_split"]) == (f"human-proxy/{layout}-v1", "held-out")


@pytest.mark.parametrize("layout", LAYOUTS)
def test_bc_train_partners_are_train_visible(layout):
    manifest = json.loads(bc.manifest_path("train", layout).read_text())
    assert (manifest["id"], manifest["registry_split"]) == (
        f"bc-train/{layout}-v1",
        "train-visible",
    )


@pytest.mark.parametrize("layout", LAYOUTS)
def test_bundled_bc_pair_delivers_soup(layout):
    a = bc_play.BCAgent(bc.checkpoint_path("train", layout))
    b = bc_play.BCAgent(bc.checkpoint_path("test", layout))
    assert play(layout, a, b, 8, 0).returns.sum() > 0


# -- commands ------------------------------------------------------------------------------------


def _run(module, argv):
    """Parse argv with only `module`'s subcommand and run it."""
    import argparse

    parser = argparse.ArgumentParser()
    module.register(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.run(args)


def test_train_partners_refuses_the_ablation_over_the_bundled_partners():
    from ahtbench.commands import train_partners

    with pytest.raises(UserError, match="--out"):
        _run(train_partners, ["train-partners", "bc", "--keep-joint-waits"])


def test_train_partners_refuses_an_unknown_layout():
    from ahtbench.commands import train_partners

    with pytest.raises(UserError, match="unknown layout 'kitchen'"):
        _run(train_partners, ["train-partners", "bc", "--layouts", "kitchen"])


def test_cli_lists_the_bc_commands():
    from ahtbench import cli

    assert {
        "ahtbench.commands.data",
        "ahtbench.commands.train_partners",
        "ahtbench.commands.report_bc",
    } <= set(cli.COMMAND_MODULES)


# -- registry ------------------------------------------------------------------------------------

BC_SPECS = [s for s in partners.PARTNERS.values() if s.factory == "ahtbench.train.bc:bc_partner"]


@pytest.mark.parametrize("spec", BC_SPECS, ids=lambda s: s.id)
def test_registered_bc_partner_pins_its_manifests_sha256(spec):
    manifest = json.loads((partners.REPO_ROOT / spec.asset).with_suffix(".json").read_text())
    assert spec.sha256 == manifest["file_sha256"]


@pytest.mark.parametrize("spec", BC_SPECS, ids=lambda s: s.id)
def test_registered_bc_partner_split_matches_its_manifest(spec):
    manifest = json.loads((partners.REPO_ROOT / spec.asset).with_suffix(".json").read_text())
    assert (spec.id, str(spec.split)) == (manifest["id"], manifest["registry_split"])


@pytest.mark.parametrize("layout", LAYOUTS)
def test_registry_holds_a_held_out_human_proxy_per_layout(layout):
    assert partners.get_spec(f"human-proxy/{layout}-v1").split == partners.Split.HELD_OUT


@pytest.mark.parametrize("layout", LAYOUTS)
def test_training_loader_refuses_human_proxies(layout):
    with pytest.raises(partners.HeldOutPartnerError):
        partners.load_for_training(f"human-proxy/{layout}-v1")


@pytest.mark.parametrize("layout", LAYOUTS)
def test_training_loader_gives_the_bc_train_partner(layout):
    assert isinstance(partners.load_for_training(f"bc-train/{layout}-v1"), bc_play.BCAgent)


# -- with the human data -------------------------------------------------------------------------


@pytest.mark.data
@needs_data
@pytest.mark.parametrize("layout", LAYOUTS)
def test_bc_train_predicts_held_out_humans_better_than_their_action_frequencies(layout):
    games = humandata.load(layout, "test")
    agent = bc_play.BCAgent(bc.checkpoint_path("train", layout))
    x, y, _ = bc.dataset(games, agent.feature_kind, drop_joint_waits=True)
    _, ce = bc.evaluate_net(agent.net, x, y)
    freq = np.bincount(y, minlength=6) / y.size
    assert ce < -np.mean(np.log(freq[y]))


@pytest.mark.data
@needs_data
def test_dataset_without_joint_waits_has_no_frame_where_both_players_stay():
    games = humandata.load("cramped_room", "train")
    _, y, _ = bc.dataset(games, "hand", drop_joint_waits=True)
    n = y.size // 2
    assert not ((y[:n] == Action.STAY) & (y[n:] == Action.STAY)).any()


@pytest.mark.data
@pytest.mark.slow
@needs_data
def test_training_the_selected_seed_again_reproduces_the_bundled_checkpoint(tmp_path):
    bundled = json.loads(bc.manifest_path("train", "cramped_room").read_text())
    config = bc.BCConfig(seeds=(bundled["seed"],))
    manifest = bc.train_partner("cramped_room", "train", config=config, out_dir=tmp_path)
    assert manifest["file_sha256"] == bundled["file_sha256"]


@pytest.mark.parametrize(("split", "layout"), BUNDLED)
def test_bundled_partner_is_the_median_self_play_seed(split, layout):
    selection = json.loads(bc.manifest_path(split, layout).read_text())["seed_selection"]
    returns = sorted((c["self_play_return"], c["seed"]) for c in selection["candidates"])
    manifest = json.loads(bc.manifest_path(split, layout).read_text())
    assert returns[(len(returns) - 1) // 2][1] == manifest["seed"]
