import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ahtbench import nets
from ahtbench.errors import UserError
from ahtbench.partners import HeldOutPartnerError, PartnerRegistry, spec_from_dict
from ahtbench.rollout import play
from ahtbench.train import entries, population, runs
from ahtbench.train import plan as train_plan
from ahtbench.train import reference as ref

ENTRIES = ("sp", "br8", "br-hgamma")
SMOKE = entries.BUDGETS["smoke"]


@pytest.fixture(scope="module", autouse=True)
def own_cache(tmp_path_factory):
    """Resume state and cached population agents go to a cache of this module's own (also seen
    by worker processes, which inherit the environment), never the user's."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AHTBENCH_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    rows = ref.train_reference(["cramped_room"], ENTRIES, SMOKE, out)
    return out, rows


def test_smoke_budget_writes_every_requested_entry_for_every_training_seed(smoke):
    out, rows = smoke
    expected = [(key, k) for key in ENTRIES for k in entries.TRAINING_SEEDS]
    assert [(r["entry"], r["training_seed"]) for r in rows] == expected
    names = [entries.ENTRIES[key].checkpoint_name(k) for key, k in expected]
    assert names[:3] == ["sp.pt", "sp-seed1.pt", "sp-seed2.pt"]
    assert all((out / "cramped_room" / name).is_file() for name in names)


def test_sp_of_training_seed_k_is_population_agent_k(smoke):
    out, _ = smoke
    for k in entries.TRAINING_SEEDS:
        copy = nets.read_manifest(out / "cramped_room" / entries.ENTRIES["sp"].checkpoint_name(k))
        agent = nets.read_manifest(out / "cramped_room" / "population" / f"sp-s{k}.pt")
        assert copy.extra["training_seed"] == k and copy.extra["source_sha256"] == agent.sha256


def test_best_response_training_seeds_are_distinct_ppo_seeds_over_one_population(smoke):
    out, _ = smoke
    manifests = [
        nets.read_manifest(out / "cramped_room" / entries.ENTRIES["br8"].checkpoint_name(k))
        for k in entries.TRAINING_SEEDS
    ]
    assert [m.seed for m in manifests] == [1 + k for k in entries.TRAINING_SEEDS]
    assert len({m.sha256 for m in manifests}) == len(manifests)
    assert all(m.extra["partners"] == manifests[0].extra["partners"] for m in manifests)


def test_resume_state_lives_outside_the_output_folder(smoke, monkeypatch):
    out, _ = smoke
    assert runs.work_dir(out).is_relative_to(runs.cache_dir())
    assert not list(out.rglob("*.resume.pt*"))


def test_paper_hspeed_entry_is_p1_and_p0_and_the_five_speed_variant_has_its_own_name():
    paper, five = entries.ENTRIES["br-hspeed"], entries.ENTRIES["br-hspeed5"]
    assert paper.label == "BR(H_speed)" and paper.speeds == (1.0, 0.0)
    assert five.label == "BR(H_speed, 5 speeds)" and five.speeds == (0.0, 0.25, 0.5, 0.75, 1.0)
    assert paper.partners == five.partners == ("sp-s0",)


def test_full_budget_changes_the_counter_circuit_recipe_only():
    full = entries.BUDGETS["full"]
    sp = runs.run_config("counter_circuit", full, "sp_steps")
    assert (
        sp.shaped_reward_fraction == 1.0 and sp.env_steps == full.recipe("counter_circuit").sp_steps
    )
    br = ref.best_response_config("counter_circuit", entries.ENTRIES["br8"], full, 2)
    assert br.shaped_reward_fraction == 1.0 and br.seed == 3
    plain = runs.run_config("cramped_room", full, "sp_steps")
    assert plain.shaped_reward_fraction == 0.5 and plain.env_steps == 5_000_000


def test_recipe_changes_are_written_into_the_manifest(tmp_path):
    from dataclasses import replace

    recipe = entries.Recipe(SMOKE.sp_steps, SMOKE.br_steps, (("ent_coef", 0.05),))
    budget = replace(SMOKE, name="smoke-entropy", layouts=(("cramped_room", recipe),))
    population.train_self_play("cramped_room", [3], budget, tmp_path)
    manifest = nets.read_manifest(tmp_path / "sp-s3.pt")
    assert manifest.extra["recipe_changes"] == {"ent_coef": 0.05}
    assert manifest.extra["config"]["ent_coef"] == 0.05


def test_a_checkpoint_of_another_budget_is_retrained_not_kept(smoke, tmp_path):
    from dataclasses import replace

    out, _ = smoke
    target = tmp_path / "cramped_room"
    for name in ("br8.pt", "br8.json", "br8.csv"):
        (target / name).parent.mkdir(parents=True, exist_ok=True)
        (target / name).write_bytes((out / "cramped_room" / name).read_bytes())
    longer = replace(SMOKE, name="smoke-longer", br_steps=2 * SMOKE.br_steps)
    ref.train_reference(["cramped_room"], ["br8"], longer, tmp_path, training_seeds=[0])
    manifest = nets.read_manifest(target / "br8.pt")
    assert manifest.extra["budget"] == "smoke-longer" and manifest.steps == longer.br_steps


def test_finished_population_agents_are_restored_from_the_cache(smoke, tmp_path, monkeypatch):
    out, _ = smoke
    first = nets.read_manifest(out / "cramped_room" / "population" / "sp-s0.pt")

    def no_training(*args, **kwargs):
        raise AssertionError("trained again instead of restoring from the cache")

    monkeypatch.setattr(population, "train", no_training)
    population.train_self_play("cramped_room", list(range(8)), SMOKE, tmp_path)
    assert nets.read_manifest(tmp_path / "sp-s0.pt").sha256 == first.sha256


def test_plan_lists_runs_with_steps_and_marks_what_is_done(smoke, tmp_path):
    out, _ = smoke
    rows = train_plan.plan(["cramped_room"], ["br8"], SMOKE, out)
    assert [r["run"] for r in rows] == ["self-play seeds 0-7"] + [
        f"BR(8) seed {k}" for k in entries.TRAINING_SEEDS
    ]
    assert all(r["done"] and r["estimate_s"] == 0 for r in rows)
    fresh = train_plan.plan(["cramped_room"], ["br8"], entries.BUDGETS["full"], tmp_path)
    assert not any(r["done"] for r in fresh)
    assert fresh[0]["env_steps"] == 8 * 5_000_000 and fresh[1]["env_steps"] == 10_000_000
    assert fresh[0]["estimate_s"] == pytest.approx(
        8 * 5_000_000 / train_plan.POPULATION_STEPS_PER_S
    )


def test_plan_command_prints_the_total_and_trains_nothing(tmp_path, capsys):
    from ahtbench import cli

    code = cli.main(
        [
            "train-reference",
            "--plan",
            "--budget",
            "full",
            "--entries",
            "sp",
            "--seeds",
            "0",
            "--out",
            str(tmp_path),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0 and "2 of 2 runs to train: 5,000,000 env steps" in printed
    assert not list(tmp_path.iterdir())


def test_plan_json_lists_every_run_the_table_shows(tmp_path, capsys):
    from ahtbench import cli

    argv = ["train-reference", "--plan", "--budget", "full", "--entries", "sp", "--seeds", "0"]
    assert cli.main([*argv, "--out", str(tmp_path / "out"), "--json", "-"]) == 0
    runs = json.loads(capsys.readouterr().out)
    assert len(runs) == 2 and sum(r["env_steps"] for r in runs) == 5_000_000


def test_unknown_training_seed_is_one_line(tmp_path, capsys):
    from ahtbench import cli

    code = cli.main(["train-reference", "--seeds", "0,7", "--out", str(tmp_path)])
    assert code == 2 and "training seeds must be among 0, 1, 2" in capsys.readouterr().err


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
        population.sp_partner_id(s, "cramped_room") for s in entries.LOW_GAMMA_SEEDS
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
    ref.train_reference(["cramped_room"], ["br8"], SMOKE, out)
    assert path.stat().st_mtime_ns == before


def test_best_response_refuses_a_held_out_partner(tmp_path):
    registry = PartnerRegistry()
    registry.register(
        spec_from_dict(
            {
                "id": population.sp_partner_id(0, "cramped_room"),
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
        population.train_self_play(
            "cramped_room", [0, entries.HELD_OUT_SP_SEEDS[0]], entries.BUDGETS["smoke"], tmp_path
        )


def test_training_seeds_and_held_out_seeds_are_disjoint():
    used = {s for e in entries.ENTRIES.values() for s in e.self_play_seeds} | {0}
    assert not used & set(entries.HELD_OUT_SP_SEEDS)


def test_unknown_entry_lists_the_entries(tmp_path):
    with pytest.raises(UserError, match="choose from sp, br8"):
        ref.train_reference(["cramped_room"], ["br64"], entries.BUDGETS["smoke"], tmp_path)


def test_self_play_index_round_trips(tmp_path):
    path = tmp_path / "index.json"
    population.write_index({"a/cramped_room-v1": {"id": "a/cramped_room-v1"}}, path)
    assert population.read_index(path) == {"a/cramped_room-v1": {"id": "a/cramped_room-v1"}}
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
    per_layout = len(entries.TRAINING_SEEDS)
    assert [r["layout"] for r in rows] == [lay for lay in layouts for _ in range(per_layout)]
    assert seen == set(layouts)
    held = population.read_index(index)
    for layout in layouts:
        assert (tmp_path / "out" / layout / "sp.pt").is_file()
        for seed in entries.HELD_OUT_SP_SEEDS:
            assert held[population.sp_partner_id(seed, layout)]["split"] == "held-out"


def test_every_self_play_agent_records_its_return_with_itself(smoke):
    out, _ = smoke
    for path in (out / "cramped_room" / "population").glob("sp-s*.pt"):
        if "-" in path.stem.removeprefix("sp-s"):
            continue  # a snapshot checkpoint (sp-s0-half): a point of the agent's training
        extra = nets.read_manifest(path).extra
        assert extra["self_play_eval"]["games"] == population.SELF_PLAY_EVAL_GAMES
        assert extra["self_play_return"] >= 0
    sp = nets.read_manifest(out / "cramped_room" / "sp.pt").extra
    agent = nets.read_manifest(out / "cramped_room" / "population" / "sp-s0.pt").extra
    assert sp["self_play_return"] == agent["self_play_return"]


def test_measured_self_play_return_is_kept_and_the_weights_untouched(smoke, tmp_path):
    out, _ = smoke
    for suffix in (".pt", ".json"):
        source = out / "cramped_room" / "population" / f"sp-s1{suffix}"
        (tmp_path / f"a{suffix}").write_bytes(source.read_bytes())
    before = nets.read_manifest(tmp_path / "a.pt")
    assert population.measure_self_play(tmp_path / "a.pt") == before.extra["self_play_return"]
    assert nets.read_manifest(tmp_path / "a.pt").sha256 == before.sha256


def test_train_partners_self_play_trains_and_registers_the_held_out_seeds(tmp_path, capsys):
    from ahtbench import cli

    argv = ["train-partners", "self-play", "--layouts", "cramped_room", "--budget", "smoke"]
    argv += ["--out", str(tmp_path), "--threads", "1"]
    assert cli.main([*argv, "--json", str(tmp_path / "report" / "trained.json")]) == 0
    index = population.read_index(tmp_path / "self-play.json")
    reported = json.loads((tmp_path / "report" / "trained.json").read_text())
    assert reported["partners"].keys() == index.keys()
    assert sorted(index) == [
        population.sp_partner_id(s, "cramped_room") for s in entries.HELD_OUT_SP_SEEDS
    ]
    for spec in index.values():
        manifest = nets.read_manifest(Path(spec["asset"]))
        assert spec["split"] == "held-out" and spec["sha256"] == manifest.sha256
        assert manifest.extra["budget"] == "smoke" and "self_play_return" in manifest.extra
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cramped_room").glob("*.pt")}
    capsys.readouterr()
    assert cli.main(argv) == 0  # trained with this recipe: kept, not retrained
    after = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cramped_room").glob("*.pt")}
    assert after == before and "registered in" in capsys.readouterr().out


class _Interrupted(Exception):
    pass


def test_a_resumed_agents_wall_time_counts_the_attempt_it_resumed(tmp_path):
    """The manifest's wall time is the training's, as in the curve: an attempt that paused a
    second and was stopped after its resume file was saved still counts once resumed."""
    import time

    def pause_then_stop(row: dict) -> None:
        if row["update"] == 1:
            time.sleep(1.0)
        elif row["update"] == 2:  # the resume file saved at update 2 holds that second
            raise _Interrupted

    with pytest.raises(_Interrupted):
        population.train_self_play(
            "cramped_room", [5], SMOKE, tmp_path, progress=pause_then_stop, save_every_s=0.0
        )
    population.train_self_play("cramped_room", [5], SMOKE, tmp_path)
    manifest = nets.read_manifest(tmp_path / "sp-s5.pt")
    with open(tmp_path / "sp-s5.csv") as f:
        last_row = list(csv.DictReader(f))[-1]
    assert manifest.extra["wall_time_s"] >= 1.0
    assert manifest.extra["wall_time_s"] == pytest.approx(float(last_row["seconds"]), abs=0.1)


# --- entries as lists of partners: PPO_BC, FCP -------------------------------------------------


def test_an_entry_of_non_self_play_partners_trains_reproducibly(tmp_path):
    """PPO_BC names the train-split BC human, no population agent: two runs, one sha256."""
    entry = entries.ENTRIES["ppo-bc"]
    assert entry.self_play_seeds == () and entry.partners == ("bc-train",)
    registry = ref.training_registry({})
    first, second = (  # one file name: torch.save writes the name into the archive
        ref.train_best_response("cramped_room", entry, SMOKE, tmp_path / n / "bc.pt", registry)
        for n in ("a", "b")
    )
    assert first.sha256 == second.sha256
    assert first.extra["partners"] == ["bc-train/cramped_room-v1"]


def test_a_bc_partner_acts_from_observations_and_reproduces_with_resume(tmp_path):
    """The BC partner's random state and anti-stuck history are part of the resume state: a run
    stopped after its first save continues to the checkpoint an unbroken run writes."""
    from ahtbench.train import ppo

    entry = entries.ENTRIES["ppo-bc"]
    config = ref.best_response_config("cramped_room", entry, SMOKE, 0)
    registry = ref.training_registry({})

    def pool():
        ids = entry.partner_ids("cramped_room")
        return ppo.PartnerPool([registry.load_for_training(i) for i in ids], "cramped_room")

    whole = ppo.train(config, partners=pool())
    resume = tmp_path / "run.resume.pt"

    class Stop(Exception):
        pass

    def stop_after_first(row):
        if resume.is_file():
            raise Stop

    with pytest.raises(Stop):
        ppo.train(
            config, partners=pool(), resume_file=resume, save_every_s=0, on_update=stop_after_first
        )
    resumed = ppo.train(config, partners=pool(), resume_file=resume)
    import torch

    for a, b in zip(whole.net.parameters(), resumed.net.parameters(), strict=True):
        assert torch.equal(a, b)


def test_fcp_takes_the_checkpoint_nearest_half_of_the_final_return():
    nan = float("nan")
    curve = [(0, nan), (10, 0.0), (20, 40.0), (30, 90.0), (40, 130.0), (50, 200.0)]
    # half of 200 is 100: 90 (update 30) is nearer than 130
    assert population.half_return_update(curve) == 30
    assert population.snapshot_choice(curve) == {"init": 0, "half": 30}
    # a tie goes to the earlier checkpoint; NaN never counts
    assert population.half_return_update([(0, nan), (5, 40.0), (9, 60.0), (12, 100.0)]) == 5
    # no finished episode at all (a smoke run): the snapshot nearest half of the updates
    assert population.half_return_update([(0, nan), (1, nan), (2, nan), (3, nan), (4, nan)]) == 2


def test_population_agents_keep_their_fcp_checkpoints_and_register_them(smoke):
    out, _ = smoke
    folder = out / "cramped_room" / "population"
    manifest = nets.read_manifest(folder / "sp-s0.pt")
    kept = manifest.extra["snapshots"]
    updates = [x["update"] for x in kept]  # evenly spaced, the start and the end included
    config = runs.run_config("cramped_room", SMOKE, "sp_steps")
    assert updates == sorted(set(updates)) and updates[0] == 0 and updates[-1] == config.updates
    assert kept[-1]["env_steps"] == manifest.steps
    for tag in entries.SNAPSHOT_TAGS:
        snap = nets.read_manifest(population.snapshot_path(folder, 0, tag))
        (chosen,) = [x for x in kept if tag in x["tags"]]
        assert snap.sha256 == chosen["sha256"] and snap.steps == chosen["env_steps"]
    specs = population.train_self_play("cramped_room", [0], SMOKE, folder)
    assert {"sp-s0-init/cramped_room-v1", "sp-s0-half/cramped_room-v1"} <= set(specs)
    assert all(specs[i]["split"] == "train-visible" for i in specs)


def test_fcp_trains_against_24_partners_at_three_points_of_eight_seeds(tmp_path):
    fcp = entries.ENTRIES["fcp"]
    assert fcp.label == "FCP(8)" and len(fcp.partners) == 24
    assert fcp.self_play_seeds == tuple(range(8))
    assert fcp.partners[:3] == ("sp-s0-init", "sp-s0-half", "sp-s0")
    rows = ref.train_reference(["cramped_room"], ["fcp"], SMOKE, tmp_path, training_seeds=[0])
    manifest = nets.read_manifest(tmp_path / "cramped_room" / "fcp.pt")
    assert manifest.extra["partners"] == fcp.partner_ids("cramped_room")
    assert rows[0]["label"] == "FCP(8)"


@pytest.mark.parametrize("partner", ["human-proxy", "sp-s1000", "chef-slowed-0.5", "no-such"])
def test_a_held_out_partner_in_an_entry_is_refused_with_one_line(partner, tmp_path):
    entry = entries.Entry("mine", "Mine", (partner,))
    with pytest.raises(UserError) as err:
        ref.check_partners(entry, "cramped_room")
    assert "\n" not in str(err.value) and partner in str(err.value)
    assert "held" in str(err.value) or "unknown" in str(err.value)
