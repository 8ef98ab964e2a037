import csv
import json

import numpy as np
import pytest

from ahtbench import nets
from ahtbench.errors import UserError
from ahtbench.partners import HeldOutPartnerError, PartnerRegistry, spec_from_dict
from ahtbench.rollout import play
from ahtbench.train import entries
from ahtbench.train import reference as ref

ENTRIES = ("sp", "br8", "br-hgamma")


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    rows = ref.train_reference(["cramped_room"], ENTRIES, entries.BUDGETS["smoke"], out)
    return out, rows


def test_smoke_budget_writes_every_requested_entry(smoke):
    out, rows = smoke
    assert [r["entry"] for r in rows] == list(ENTRIES)
    assert all((out / "cramped_room" / f"{key}.pt").is_file() for key in ENTRIES)


@pytest.mark.parametrize("key", ENTRIES)
def test_entry_manifest_records_provenance(smoke, key):
    out, _ = smoke
    manifest = nets.read_manifest(out / "cramped_room" / f"{key}.pt")  # also checks the sha256
    assert manifest.trainer == "ppo" and manifest.steps > 0
    assert {"config", "wall_time_s", "git_revision", "budget"} <= set(manifest.extra)


@pytest.mark.parametrize("key", ENTRIES)
def test_entry_has_a_learning_curve(smoke, key):
    out, _ = smoke
    with open(out / "cramped_room" / f"{key}.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and {"env_steps", "episode_return", "entropy"} <= set(rows[0])


def test_best_responses_name_their_partners(smoke):
    out, _ = smoke
    manifest = nets.read_manifest(out / "cramped_room" / "br-hgamma.pt")
    assert manifest.extra["partners"] == [
        ref.sp_partner_id(s, "cramped_room") for s in entries.LOW_GAMMA_SEEDS
    ]


def test_low_gamma_partners_are_trained_with_their_discount(smoke):
    out, _ = smoke
    manifest = nets.read_manifest(out / "cramped_room" / "population" / "sp-s100.pt")
    assert manifest.extra["config"]["gamma"] == entries.LOW_GAMMAS[0]


def test_entries_play_a_full_episode(smoke):
    out, _ = smoke
    agent = nets.PolicyAgent.from_checkpoint(out / "cramped_room" / "br8.pt")
    episodes = play("cramped_room", agent, agent, 2, seed=0)
    assert episodes.returns.shape == (2,) and np.isfinite(episodes.returns).all()


def test_rerun_keeps_existing_checkpoints(smoke):
    out, _ = smoke
    path = out / "cramped_room" / "br8.pt"
    before = path.stat().st_mtime_ns
    ref.train_reference(["cramped_room"], ["br8"], entries.BUDGETS["smoke"], out)
    assert path.stat().st_mtime_ns == before


def test_best_response_refuses_a_held_out_partner(tmp_path):
    registry = PartnerRegistry()
    registry.register(
        spec_from_dict(
            {
                "id": ref.sp_partner_id(0, "cramped_room"),
                "category": "self-play",
                "split": "held-out",
                "layout": "cramped_room",
                "factory": "ahtbench.agent:IdleAgent",
            }
        )
    )
    with pytest.raises(HeldOutPartnerError, match="held out"):
        ref.train_best_response(
            "cramped_room",
            entries.ENTRIES["br-hspeed"],
            entries.BUDGETS["smoke"],
            tmp_path / "x.pt",
            registry,
        )


def test_training_populations_refuse_reserved_held_out_seeds(tmp_path):
    with pytest.raises(UserError, match="reserved"):
        ref.train_self_play(
            "cramped_room", [0, entries.HELD_OUT_SP_SEEDS[0]], entries.BUDGETS["smoke"], tmp_path
        )


def test_training_seeds_and_held_out_seeds_are_disjoint():
    used = {s for e in entries.ENTRIES.values() for s in e.partner_seeds} | {0}
    assert not used & set(entries.HELD_OUT_SP_SEEDS)


def test_unknown_entry_lists_the_entries(tmp_path):
    with pytest.raises(UserError, match="choose from sp, br8"):
        ref.train_reference(["cramped_room"], ["br64"], entries.BUDGETS["smoke"], tmp_path)


def test_self_play_index_round_trips(tmp_path):
    path = tmp_path / "index.json"
    ref.write_index({"a/cramped_room-v1": {"id": "a/cramped_room-v1"}}, path)
    assert ref.read_index(path) == {"a/cramped_room-v1": {"id": "a/cramped_room-v1"}}
    assert json.loads(path.read_text())[0]["id"] == "a/cramped_room-v1"


def test_workers_train_layouts_in_parallel_and_register_their_held_out_partners(tmp_path):
    layouts = ["cramped_room", "counter_circuit"]
    index = tmp_path / "self-play.json"
    seen = set()
    rows = ref.train_reference(
        layouts,
        ["sp"],
        entries.BUDGETS["smoke"],
        tmp_path / "out",
        held_out_dir=tmp_path / "held",
        index_path=index,
        progress=lambda task, total, row: seen.add(task.split(":")[0]),
        workers=2,
        threads=1,
    )
    assert [r["layout"] for r in rows] == layouts and seen == set(layouts)
    held = ref.read_index(index)
    for layout in layouts:
        assert (tmp_path / "out" / layout / "sp.pt").is_file()
        for seed in entries.HELD_OUT_SP_SEEDS:
            assert held[ref.sp_partner_id(seed, layout)]["split"] == "held-out"
