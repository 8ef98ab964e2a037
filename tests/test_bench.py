"""Engine throughput under pytest-benchmark (enable with --benchmark-enable); no timed asserts."""

import json

import numpy as np
import pytest

from ahtbench.bench.throughput import bench_env
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.overcooked.observe import observe


def test_step_and_observe_1024_cramped_room_games(benchmark):
    layout = LAYOUTS["cramped_room"]
    rng = np.random.default_rng(0)
    state = engine.reset(layout, 1024, 0)
    obs = observe(state)
    actions = rng.integers(0, 6, size=(1024, 2))

    def one_step():
        nonlocal state
        state, reward, _, _ = engine.step(state, actions)
        observe(state, out=obs)
        return reward

    reward = benchmark(one_step)
    assert reward.shape == (1024,)


def test_bench_env_reports_steps_per_second():
    result = bench_env(LAYOUTS["cramped_room"], batch=8, steps=500)
    assert (
        result["env_steps_per_s"] > 0
        and result["batch"] == 8
        and result["layout"] == "cramped_room"
    )


@pytest.mark.parametrize("members", [1, 2])
def test_bench_train_writes_the_rate_counting_every_members_env_steps(tmp_path, members):
    from ahtbench.cli import main

    out = tmp_path / "train.json"
    args = ["bench", "train", "--steps", "8192", "--threads", "1", "--json", str(out)]
    assert main([*args, "--members", str(members)]) == 0
    figures = json.loads(out.read_text())
    assert figures["env_steps"] == members * 8192 and figures["members"] == members
    assert figures["env_steps_per_s"] > 0 and "final_return" in figures


def test_bench_train_takes_another_batch_shape_and_reports_it(tmp_path):
    from ahtbench.cli import main

    out = tmp_path / "train.json"
    args = ["bench", "train", "--steps", "256", "--threads", "1", "--json", str(out)]
    assert main([*args, "--games", "4", "--rollout-steps", "16", "--minibatches", "2"]) == 0
    figures = json.loads(out.read_text())
    assert (figures["games"], figures["rollout_steps"], figures["minibatches"]) == (4, 16, 2)
    assert figures["env_steps"] == 256


def test_bench_train_takes_the_shaping_fraction_and_reports_it(tmp_path):
    from ahtbench.cli import main

    out = tmp_path / "train.json"
    args = ["bench", "train", "--steps", "256", "--threads", "1", "--json", str(out)]
    assert (
        main([*args, "--games", "4", "--rollout-steps", "16", "--set", "shaped_reward_fraction=1"])
        == 0
    )
    assert json.loads(out.read_text())["shaped_reward_fraction"] == 1.0


@pytest.mark.parametrize(
    "bad",
    [
        ["--minibatches", "0"],
        ["--games", "1", "--rollout-steps", "1", "--minibatches", "3"],
        ["--set", "shaped_reward_fraction=0"],
        ["--set", "ent_coef=lots"],
        ["--set", "seed=3"],
    ],
)
def test_bench_train_refuses_impossible_batch_shapes(bad, capsys):
    from ahtbench.cli import main

    assert main(["bench", "train", "--steps", "64", *bad]) == 2
    assert "error:" in capsys.readouterr().err


def test_bench_evaluate_reports_both_evaluations_and_the_time_split(tmp_path):
    from ahtbench.bench.throughput import bench_evaluate
    from ahtbench.evaluate import Reference

    refs = (Reference("reference:circling", "tests.fixtures.fake_partners:CirclingAgent"),)
    figures = bench_evaluate(
        tmp_path / "r.sqlite",
        episodes=2,
        workers=1,
        registry="tests.fixtures.fake_partners",
        references=refs,
    )
    stored = figures["stored"]
    # the fake registry: three held-out partners on each of two layouts
    assert stored["pairs"] == 6 and stored["env_steps"] == 6 * 2 * 2 * 400
    assert set(stored["split_s"]) == {"submission", "partners", "engine", "store"}
    assert all(v >= 0 for v in stored["split_s"].values()) and stored["split_s"]["engine"] > 0
    assert figures["first"]["wall_s"] > 0 and stored["env_steps_per_s"] > 0


def test_bench_evaluate_refuses_zero_episodes(capsys):
    from ahtbench.cli import main

    assert main(["bench", "evaluate", "--episodes", "0"]) == 2
    assert "must be positive" in capsys.readouterr().err


@pytest.mark.parametrize("layout", ["cramped_room", "counter_circuit"])
def test_scripted_chef_act_on_1024_games(benchmark, layout):
    """One act call of the chef at B = 1024 on observations of chef-and-chef play (the rate in
    agent-steps/s is 1024 / the median; extra_info has it)."""
    from ahtbench.scripted import ScriptedChef

    games = 1024
    chef, partner = ScriptedChef(layout), ScriptedChef(layout)
    state = engine.reset(LAYOUTS[layout], games, 0)
    chef.reset(games, 1)
    partner.reset(games, 2)
    seen = []
    for t in range(120):  # pots at every stage, items in hands and on counters
        obs = observe(state)
        if t % 10 == 9:
            seen.append(obs[0])
        actions = np.stack([chef.act(obs[0]), partner.act(obs[1])], axis=1)
        state, *_ = engine.step(state, actions)
    calls = iter(range(1 << 62))

    def one_act():
        return chef.act(seen[next(calls) % len(seen)])

    actions = benchmark(one_act)
    if benchmark.stats:
        benchmark.extra_info["agent_steps_per_s"] = games / benchmark.stats.stats.median
    assert actions.shape == (games,) and ((0 <= actions) & (actions < 6)).all()


def test_bench_evaluate_copies_the_references_from_the_bundled_file_it_is_given(
    tmp_path, monkeypatch
):
    from ahtbench.bench.throughput import bench_evaluate
    from ahtbench.evaluate import EvalConfig, Reference, evaluate

    fake = "tests.fixtures.fake_partners"
    refs = (Reference("reference:circling", f"{fake}:CirclingAgent"),)
    bundled = tmp_path / "bundled.sqlite"
    random_agent = "agents/examples/random_agent.py"
    evaluate(EvalConfig(random_agent, episodes=1, db=str(bundled), registry=fake), references=refs)

    def refuse(self, layout):
        raise AssertionError(f"{self.name} was computed, not copied")

    monkeypatch.setattr(Reference, "make", refuse)
    figures = bench_evaluate(
        tmp_path / "r.sqlite", 2, 1, registry=fake, references=refs, bundled=bundled
    )
    assert figures["first"]["pairs"] == 6


def test_bench_train_plays_each_agent_with_itself_as_train_reference_does(tmp_path):
    """A recipe search with bench train measures what the population would get: the same seeds,
    the same self-play games."""
    from ahtbench.cli import main
    from ahtbench.train import entries, population

    smoke = entries.BUDGETS["smoke"]
    out = tmp_path / "train.json"
    args = ["bench", "train", "--steps", str(smoke.sp_steps), "--threads", "1"]
    args += ["--games", str(smoke.games), "--rollout-steps", str(smoke.rollout_steps)]
    assert main([*args, "--members", "2", "--json", str(out)]) == 0
    got = json.loads(out.read_text())["self_play_returns"]
    trained = tmp_path / "population"
    population.train_self_play("cramped_room", [0, 1], smoke, trained)
    want = {str(s): population.measure_self_play(trained / f"sp-s{s}.pt") for s in (0, 1)}
    assert got == want


def test_bench_train_takes_a_layout_file(tmp_path):
    from ahtbench.cli import main

    grid = tmp_path / "tall.layout"
    grid.write_text("XXPXX\nO1 2O\nX   X\nX   X\nXDXSX\n")
    out = tmp_path / "train.json"
    args = ["bench", "train", "--layout", str(grid), "--steps", "256", "--threads", "1"]
    assert main([*args, "--games", "4", "--rollout-steps", "16", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["layout"] == str(grid)
