"""The partner registry: integrity tests generated from the registry itself, the lookup errors,
the training loader's refusal of held-out partners, and the `ahtbench partners` command."""

import argparse
import hashlib
import json
from collections import Counter

import numpy as np
import pytest

from ahtbench import partners
from ahtbench.agent import Agent, IdleAgent
from ahtbench.commands import partners as command
from ahtbench.errors import UserError
from ahtbench.hashing import sha256_file
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.partners import (
    PARTNERS,
    AssetError,
    Category,
    HeldOutPartnerError,
    PartnerError,
    PartnerRegistry,
    PartnerSpec,
    Split,
)
from ahtbench.rollout import play

# The registry's content at each partner-set version. Changing a spec changes the fingerprint:
# bump PARTNER_SET_VERSION and add its fingerprint here.
FINGERPRINTS = {
    "1": "756976801f8c639f5bc7af61bd29e0ce616dce2040ab185331195fff0ec43368",
    # 2: + the held-out self-play partners (PPO, seeds 1000 and 1001) of every layout
    "2": "2f8e73ec15809669c98c7f9a4b57c9d307cfb868a1e462dd1959d2d3c9b07266",
    # 3: the held-out self-play partners retrained at the full budget (each layout's recipe)
    "3": "dfdef5557062ad31ff1ad10d66e5779165a83b9fe82da98da6309c033237a27f",
}

ALL_IDS = list(PARTNERS)
HELD_OUT = [i for i, s in PARTNERS.items() if s.held_out]
TRAIN_VISIBLE = [i for i, s in PARTNERS.items() if not s.held_out]
WITH_ASSET = [i for i, s in PARTNERS.items() if s.asset is not None]


def asset_agent(layout: str, blob: str) -> IdleAgent:
    """Factory of the asset-backed test partners below."""
    return IdleAgent(layout)


def asset_spec_for(path, sha256: str) -> PartnerSpec:
    return partners.asset_spec(
        "test-asset",
        "cramped_room",
        Category.SELF_PLAY,
        Split.HELD_OUT,
        factory="tests.test_partners:asset_agent",
        asset=str(path),
        sha256=sha256,
        blob=str(path),
    )


# --- integrity, one test per registered partner ------------------------------------------------


@pytest.mark.parametrize("partner_id", ALL_IDS)
def test_partner_plays_a_full_episode_on_its_layout_with_valid_actions(partner_id):
    spec = PARTNERS[partner_id]
    agent = partners.build(partner_id)
    # `play` raises InvalidActionError on any malformed action.
    episodes = play(spec.layout, agent, IdleAgent(), n_games=1, seed=0)
    assert isinstance(agent, Agent) and np.isfinite(episodes.returns).all()


@pytest.mark.parametrize("partner_id", ALL_IDS)
def test_partner_id_is_its_family_layout_and_version(partner_id):
    spec = PARTNERS[partner_id]
    assert spec.id == partner_id == f"{spec.family}/{spec.layout}-v{spec.version}"


@pytest.mark.parametrize("partner_id", WITH_ASSET)
def test_partner_asset_matches_its_pinned_sha256(partner_id):
    path = partners.verify_asset(PARTNERS[partner_id])
    assert sha256_file(path) == PARTNERS[partner_id].sha256


@pytest.mark.parametrize("partner_id", HELD_OUT)
def test_training_loader_refuses_held_out_partner(partner_id):
    with pytest.raises(HeldOutPartnerError, match="held out"):
        partners.load_for_training(partner_id)


@pytest.mark.parametrize("partner_id", TRAIN_VISIBLE)
def test_training_loader_builds_train_visible_partner(partner_id):
    assert isinstance(partners.load_for_training(partner_id), Agent)


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_layout_has_at_least_10_scripted_held_out_partners_in_4_categories(layout):
    scripted = [s for s in partners.select(layout, Split.HELD_OUT) if s.asset is None]
    assert len(scripted) >= 10 and len({s.category for s in scripted}) >= 4


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_layout_keeps_train_visible_partners_for_trainers(layout):
    assert len(partners.select(layout, Split.TRAIN_VISIBLE)) >= 3


def test_train_visible_partners_never_share_a_family_with_held_out_ones():
    held = {s.family for s in PARTNERS.values() if s.held_out}
    assert not held & {s.family for s in PARTNERS.values() if not s.held_out}


def test_registry_fingerprint_is_pinned_for_the_partner_set_version():
    assert partners.fingerprint() == FINGERPRINTS.get(partners.PARTNER_SET_VERSION), (
        "the partner set changed: bump PARTNER_SET_VERSION and pin the new fingerprint"
    )


def test_registry_view_is_read_only():
    with pytest.raises(TypeError):
        PARTNERS["x/cramped_room-v1"] = PARTNERS[ALL_IDS[0]]


def test_registry_lists_partners_sorted_by_id():
    assert ALL_IDS == sorted(ALL_IDS)


# --- registering and looking up ----------------------------------------------------------------


def test_register_refuses_an_id_that_is_taken():
    registry = PartnerRegistry()
    spec = partners.scripted_spec("chef", "cramped_room", Category.BIASED, Split.HELD_OUT)
    registry.register(spec)
    with pytest.raises(ValueError, match="already registered.*-v2"):
        registry.register(spec)


def test_unknown_id_error_names_the_closest_ids():
    with pytest.raises(PartnerError, match="did you mean 'chef-slowed-0.5/cramped_room-v1'"):
        partners.get_spec("chef-slowed-0.5/cramped-v1")


def test_outdated_version_error_names_the_current_one():
    registry = PartnerRegistry()
    registry.register(
        partners.scripted_spec("chef", "cramped_room", "biased", "held-out", version=2)
    )
    with pytest.raises(PartnerError, match="outdated: use 'chef/cramped_room-v2'"):
        registry.get_spec("chef/cramped_room-v1")


def test_future_version_error_names_the_current_one():
    with pytest.raises(PartnerError, match="current version is 'chef/cramped_room-v1'"):
        partners.get_spec("chef/cramped_room-v9")


def test_id_without_version_error_names_the_versioned_id():
    with pytest.raises(PartnerError, match="no version: use 'idle/counter_circuit-v1'"):
        partners.get_spec("idle/counter_circuit")


def test_lookup_errors_are_user_errors_for_the_cli():
    assert issubclass(PartnerError, UserError) and issubclass(HeldOutPartnerError, UserError)


def test_spec_refuses_an_id_naming_another_layout():
    with pytest.raises(ValueError, match="names layout"):
        PartnerSpec(
            "chef/cramped_room-v1", "biased", "held-out", "counter_circuit", "ahtbench.biases:chef"
        )


def test_spec_refuses_an_unknown_category_and_names_the_valid_ones():
    with pytest.raises(ValueError, match="not one of human-proxy, slowed"):
        PartnerSpec(
            "bc-train/cramped_room-v1",
            "bc-train",
            "train-visible",
            "cramped_room",
            "ahtbench.train.bc:bc_partner",
        )


def test_spec_refuses_an_asset_without_sha256():
    with pytest.raises(ValueError, match="both asset and sha256"):
        PartnerSpec(
            "bc/cramped_room-v1",
            "human-proxy",
            "held-out",
            "cramped_room",
            "ahtbench.biases:chef",
            asset="x.pt",
        )


def test_spec_freezes_params_into_sorted_pairs():
    spec = partners.scripted_spec(
        "chef-x", "cramped_room", "biased", "held-out", p_act=0.5, delay=2
    )
    assert spec.params == (("delay", 2), ("p_act", 0.5)) and hash(spec)


def test_spec_from_dict_round_trips_to_dict():
    spec = PARTNERS["chef-delayed-3/coordination_ring-v1"]
    assert partners.spec_from_dict(spec.to_dict()) == spec


def test_select_filters_by_layout_split_and_category():
    specs = partners.select("counter_circuit", "held-out", "slowed")
    assert {s.family for s in specs} == {"chef-slowed-0.5", "chef-slowed-0.25"}


def test_every_layout_has_the_same_scripted_families():
    families = Counter(s.family for s in PARTNERS.values() if s.asset is None)
    assert set(families.values()) == {len(LAYOUTS)}


# --- assets ------------------------------------------------------------------------------------


def test_asset_backed_partner_builds_when_its_sha256_matches(tmp_path):
    path = tmp_path / "weights.bin"
    path.write_bytes(b"weights")
    registry = PartnerRegistry()
    spec = registry.register(asset_spec_for(path, hashlib.sha256(b"weights").hexdigest()))
    assert isinstance(registry.build(spec.id), IdleAgent)


def test_asset_backed_partner_refuses_to_build_from_a_changed_file(tmp_path):
    path = tmp_path / "weights.bin"
    path.write_bytes(b"tampered")
    spec = asset_spec_for(path, hashlib.sha256(b"weights").hexdigest())
    with pytest.raises(AssetError, match="sha256"):
        spec.make()


def test_asset_backed_partner_refuses_to_build_without_its_file(tmp_path):
    spec = asset_spec_for(tmp_path / "missing.bin", "0" * 64)
    with pytest.raises(AssetError, match="missing"):
        spec.make()


# --- the partners' own cross-play --------------------------------------------------------------


def test_crossplay_plays_every_ordered_pair_once():
    ids = ["idle/cramped_room-v1", "random/cramped_room-v1"]
    frame = partners.crossplay("cramped_room", ids, episodes=2)
    pairs = set(zip(frame.seat0, frame.seat1, strict=True))
    assert len(frame) == 4 and pairs == {(a, b) for a in ids for b in ids}


def test_crossplay_refuses_a_partner_of_another_layout():
    with pytest.raises(UserError, match="plays counter_circuit"):
        partners.crossplay("cramped_room", ["idle/counter_circuit-v1"], episodes=1)


# --- the command -------------------------------------------------------------------------------


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    command.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.run(args)


def test_partners_list_json_applies_every_filter(capsys):
    assert (
        run(
            [
                "partners",
                "list",
                "--layout",
                "forced_coord",
                "--split",
                "held-out",
                "--category",
                "delayed",
                "--json",
                "-",
            ]
        )
        == 0
    )
    ids = [s["id"] for s in json.loads(capsys.readouterr().out)]
    assert ids == ["chef-delayed-3/forced_coordination-v1", "chef-delayed-6/forced_coordination-v1"]


def test_partners_list_prints_a_table_with_the_partner_set_version(capsys):
    assert run(["partners", "list", "--layout", "cramped_room"]) == 0
    out = capsys.readouterr().out
    assert f"partners (partner set v{partners.PARTNER_SET_VERSION})" in out
    assert "idle/cramped_room-v1" in out


def test_partners_show_prints_the_spec_and_returns_with_the_chef(capsys):
    assert run(["partners", "show", "chef-slowed-0.5/cramped_room-v1", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "p_act=0.5" in out and "partner in seat 0" in out and "in seat 1" in out


def test_partners_crossplay_writes_the_matrix_as_csv_and_json(tmp_path):
    csv, js = tmp_path / "m.csv", tmp_path / "m.json"
    assert (
        run(
            [
                "partners",
                "crossplay",
                "--layout",
                "cramped_room",
                "--episodes",
                "2",
                "--partners",
                "[ir]*",
                "--csv",
                str(csv),
                "--json",
                str(js),
            ]
        )
        == 0
    )
    payload = json.loads(js.read_text())
    assert (
        len(csv.read_text().splitlines()) == 5
        and len(payload["pairs"]) == 4
        and payload["partner_set_version"] == partners.PARTNER_SET_VERSION
    )


def test_partners_crossplay_with_no_matching_partner_is_a_user_error():
    with pytest.raises(UserError, match="no partner"):
        run(["partners", "crossplay", "--layout", "cramped_room", "--partners", "nobody*"])
