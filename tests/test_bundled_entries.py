"""The bundled reference entries: every one of them, on every classic layout, is present, loads
through its agent file, carries a complete manifest, and plays a full episode."""

from pathlib import Path

import numpy as np
import pytest
import torch

from ahtbench import nets, partners
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.rollout import play
from ahtbench.scripted import ScriptedChef
from ahtbench.submission import inspect_submission, load_factory
from ahtbench.train.entries import ENTRIES, HELD_OUT_SP_SEEDS, TRAINING_SEEDS
from tests import doc_pages

REFERENCE = partners.REPO_ROOT / "agents" / "reference"
MAX_CHECKPOINT_BYTES = 2_000_000
CASES = [(layout, key) for layout in LAYOUTS for key in ENTRIES]


@pytest.mark.parametrize(("layout", "key"), CASES)
def test_bundled_entry_plays_a_full_episode_through_its_agent_file(layout, key):
    make_agent = load_factory(inspect_submission(REFERENCE / f"{key}.py"))
    agent = make_agent(layout)
    episodes = play(layout, agent, ScriptedChef(layout), 2, seed=0)
    assert episodes.returns.shape == (2,) and np.isfinite(episodes.returns).all()


SEED_CASES = [
    (layout, key, k)
    for layout, key in CASES
    for k in TRAINING_SEEDS[1:]
    if (REFERENCE / layout / ENTRIES[key].checkpoint_name(k)).is_file()
]


def test_reference_folder_holds_one_agent_file_per_entry():
    assert sorted(p.stem for p in REFERENCE.glob("*.py")) == sorted(ENTRIES)


@pytest.mark.parametrize(("layout", "key", "seed"), SEED_CASES)
def test_an_entrys_agent_file_loads_each_of_its_training_seeds(layout, key, seed):
    agent = load_factory(inspect_submission(REFERENCE / f"{key}.py", agent_seed=seed))(layout)
    stored, _ = nets.load_policy(REFERENCE / layout / ENTRIES[key].checkpoint_name(seed))
    weights = zip(agent.model.state_dict().values(), stored.state_dict().values(), strict=True)
    assert all(torch.equal(a, b) for a, b in weights)


@pytest.mark.parametrize(("layout", "key"), CASES)
def test_bundled_entry_manifest_records_how_it_was_made(layout, key):
    path = REFERENCE / layout / f"{key}.pt"
    manifest = nets.read_manifest(path)
    extra = manifest.extra
    assert manifest.layout == layout and manifest.trainer == "ppo"
    assert extra["entry"] == key and extra["budget"] in ("standard", "full")
    assert extra.get("training_seed", 0) == 0  # <key>.pt is seed 0, the one the board ranks
    assert manifest.steps > 0 and extra["wall_time_s"] > 0
    assert {"config", "git_revision", "ahtbench_version"} <= set(extra)
    assert path.stat().st_size < MAX_CHECKPOINT_BYTES
    curve = path.with_suffix(".csv").read_text().splitlines()
    assert curve[0].startswith("update,env_steps") and len(curve) > 1


@pytest.mark.parametrize("layout", LAYOUTS)
def test_held_out_self_play_partners_are_registered_for_every_layout(layout):
    ids = {s.id for s in partners.select(layout=layout, split="held-out")}
    for seed in HELD_OUT_SP_SEEDS:
        assert f"sp-s{seed}/{layout}-v1" in ids


def test_bundled_files_leave_no_resume_state_behind():
    leftovers = [str(p) for p in Path(REFERENCE).rglob("*.resume.pt*")]
    leftovers += [str(p) for p in (partners.REPO_ROOT / "partners").rglob("*.resume.pt*")]
    assert not leftovers


@pytest.mark.parametrize("layout", LAYOUTS)
def test_a_layouts_entries_and_population_share_one_budget(layout):
    import json

    keys = list(ENTRIES)
    budgets = {nets.read_manifest(REFERENCE / layout / f"{key}.pt").extra["budget"] for key in keys}
    budgets |= {m["extra"]["budget"] for m in _population_manifests(layout)}
    assert len(budgets) == 1, f"{layout} mixes budgets {sorted(budgets)}"
    if budgets == {"full"}:  # converged layouts bundle all three training seeds
        for key in keys:
            for k in (1, 2):
                manifest = json.loads((REFERENCE / layout / f"{key}-seed{k}.json").read_text())
                assert manifest["extra"]["training_seed"] == k


def _population_manifests(layout: str) -> list[dict]:
    import json

    folder = REFERENCE / layout / "population"
    return [
        json.loads(p.read_text())
        for p in sorted(folder.glob("sp-s*.json"))
        if "-" not in p.stem.removeprefix("sp-s")  # not a snapshot checkpoint (sp-s0-half)
    ]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_converged_self_play_agents_meet_their_threshold_or_are_reported_as_misses(layout):
    from ahtbench.train.entries import SELF_PLAY_THRESHOLDS

    converged = [m for m in _population_manifests(layout) if m["extra"]["budget"] == "full"]
    if not converged:
        pytest.skip(f"no --budget full population is bundled for {layout} yet")
    misses = doc_pages.blocks("self-play-misses").get(doc_pages.DOCS / "reference-entries.md", "")
    for m in converged:
        value = m["extra"]["self_play_return"]
        if value < SELF_PLAY_THRESHOLDS[layout]:
            assert f"sp-s{m['seed']}/{layout}" in misses, (
                f"sp-s{m['seed']} on {layout} returns {value} with itself, under the threshold "
                f"{SELF_PLAY_THRESHOLDS[layout]}: report it between the self-play-misses markers "
                "in docs/reference-entries.md"
            )


def test_the_bundled_board_has_every_entrys_train_fit_on_every_layout():
    from ahtbench import leaderboard as lb

    fit = lb.load_results([partners.REPO_ROOT / "leaderboard" / "results.sqlite"]).train_fit
    missing = [
        f"{key} seed {k} on {layout}"
        for layout in LAYOUTS
        for key in ENTRIES
        for k in TRAINING_SEEDS
        if not fit.get((key, k, layout))
    ]
    assert missing == []
