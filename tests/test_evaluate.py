"""Cross-play evaluation: which games are played, with which seeds, and that results are exactly
reproducible, resumable and survive a killed evaluator."""

import contextlib
import io
import json
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ahtbench import cli
from ahtbench.agent import IdleAgent
from ahtbench.errors import UserError
from ahtbench.evaluate import (
    DEFAULT_EPISODES,
    EvalConfig,
    PartnerSet,
    Reference,
    evaluate,
    game_seed,
    game_slots,
    partner_seed,
    play_layout,
    play_pair,
)
from ahtbench.overcooked.layouts import get_layout
from ahtbench.store import Store

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "agents" / "examples"
FAKE = "tests.fixtures.fake_partners"
# A cheap reference keeps these tests fast; the scripted chef is the real default.
CHEAP_REFERENCES = (Reference("reference:circling", "tests.fixtures.fake_partners:CirclingAgent"),)


@pytest.fixture(scope="module")
def partners():
    return PartnerSet(FAKE)


def _config(tmp_path, name="results.sqlite", **kwargs):
    base = dict(
        path=str(EXAMPLES / "random_agent.py"),
        layouts=("cramped_room",),
        partners="[ir]*",  # idle and random
        episodes=3,
        db=str(tmp_path / name),
    )
    return EvalConfig(**(base | kwargs))


def _run(config, partners):
    return evaluate(config, partners, references=CHEAP_REFERENCES)


def _episodes(db, name="random_agent"):
    with Store(db) as s:
        df = s.episodes()
    return df[df["name"] == name].drop(columns=["submission_id"]).reset_index(drop=True)


class SeatProbe:
    """Records where it stands at the first step: channel 0 marks the observing player."""

    def __init__(self):
        self.first = None

    def reset(self, n_games, seed):
        self.first = None

    def act(self, obs):
        if self.first is None:
            self.first = obs[..., 0].reshape(len(obs), -1).argmax(axis=1)
        return np.full(len(obs), 4)


def test_pair_plays_the_agent_in_seat_0_then_seat_1():
    layout = get_layout("cramped_room")
    probe = SeatProbe()
    play_pair(probe, IdleAgent(), "cramped_room", 3, seed=1, partner_seed=2)
    assert probe.first.tolist() == [layout.starts[0]] * 3 + [layout.starts[1]] * 3


def test_pair_returns_have_one_row_per_seat():
    out = play_pair(IdleAgent(), IdleAgent(), "cramped_room", 3, seed=1, partner_seed=2)
    assert out.returns.shape == out.shaped.shape == out.partner_shaped.shape == (2, 3)


def test_game_seed_is_stable_across_processes():
    # A fixed value: changing the derivation would silently change every stored seed.
    assert game_seed(0, "cramped_room") == 63229688705766166


def test_game_seeds_differ_between_layouts():
    assert game_seed(0, "cramped_room") != game_seed(0, "counter_circuit")


def test_partner_seeds_differ_between_partners():
    assert partner_seed(1, "a/cramped_room-v1") != partner_seed(1, "b/cramped_room-v1")


class Recorder:
    """Remembers its reset arguments and first observation batch."""

    seen: list = []

    def reset(self, n_games, seed):
        self.seen.append([n_games, seed])

    def act(self, obs):
        if len(self.seen[-1]) == 2:
            self.seen[-1].append(obs.copy())
        return np.full(len(obs), 4)


class ObsHashAgent:
    """Deterministic and different in every game: the action is a hash of the observation."""

    def reset(self, n_games, seed):
        pass

    def act(self, obs):
        flat = obs.reshape(len(obs), -1).astype(np.int64)
        return (flat * np.arange(1, flat.shape[1] + 1)).sum(axis=1) % 6


OBS_HASH_AGENT_FILE = (
    "import numpy as np\n"
    "class ObsHashAgent:\n"
    "    def reset(self, n_games, seed):\n"
    "        pass\n"
    "    def act(self, obs):\n"
    "        flat = obs.reshape(len(obs), -1).astype(np.int64)\n"
    "        return (flat * np.arange(1, flat.shape[1] + 1)).sum(axis=1) % 6\n"
    "def make_agent(layout):\n"
    "    return ObsHashAgent()\n"
)

# Stochastic partners of every kind that draw their own random numbers (each on its own games).
BATCH_PARTNERS = (
    "chef-delayed-3/cramped_room-v1",
    "chef-noisy-0.3/cramped_room-v1",
    "chef-slowed-0.5/cramped_room-v1",
    "chef-put-onion-everywhere/cramped_room-v1",
    "random/cramped_room-v1",
    "sp-s1000/cramped_room-v1",
    "human-proxy/cramped_room-v1",
)


def test_layout_batch_gives_every_pair_the_games_of_play_pair():
    from ahtbench import partners as registry

    seed, n = game_seed(0, "cramped_room"), 4
    seeds = [partner_seed(seed, p) for p in BATCH_PARTNERS]
    batch = play_layout(
        ObsHashAgent(),
        [registry.build(p) for p in BATCH_PARTNERS],
        "cramped_room",
        n,
        seed,
        seeds,
    )
    for partner_id, p_seed, got in zip(BATCH_PARTNERS, seeds, batch.pairs, strict=True):
        alone = play_pair(
            ObsHashAgent(), registry.build(partner_id), "cramped_room", n, seed, p_seed
        )
        for name in ("returns", "shaped", "partner_shaped"):
            assert np.array_equal(getattr(got, name), getattr(alone, name)), (partner_id, name)
    assert sum(o.returns.sum() for o in batch.pairs) > 0  # the games are not all empty


@pytest.mark.parametrize("isolation", ["none", "process"])
def test_a_sandboxed_submission_sees_the_observations_a_plain_agent_sees(tmp_path, isolation):
    """A sandbox's batch is written where its submission reads it (`obs_buffer`), not copied."""
    from ahtbench import partners as registry
    from ahtbench.sandbox import Limits, Sandbox
    from ahtbench.submission import inspect_submission

    path = tmp_path / "obs_hash.py"
    path.write_text(OBS_HASH_AGENT_FILE)
    seed, n = game_seed(0, "coordination_ring"), 3
    ids = [p.replace("cramped_room", "coordination_ring") for p in BATCH_PARTNERS]
    seeds = [partner_seed(seed, p) for p in ids]

    def play(agent):
        partners = [registry.build(p) for p in ids]
        return play_layout(agent, partners, "coordination_ring", n, seed, seeds).pairs

    with Sandbox(inspect_submission(str(path)), Limits(isolation=isolation)) as sandbox:
        sandboxed = play(sandbox.agent("coordination_ring"))
    plain = play(ObsHashAgent())
    for got, want in zip(sandboxed, plain, strict=True):
        for name in ("returns", "shaped", "partner_shaped"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), name


def test_layout_batch_gives_each_partner_its_own_observation_buffer():
    from ahtbench.agent import RandomAgent

    class Keeper(RandomAgent):  # moving at random, so the two partners' games differ
        def act(self, obs):
            self.kept = obs  # a reference, as a partner may keep one
            self.seen = obs.copy()
            return super().act(obs)

    partners = [Keeper(), Keeper()]
    seed = game_seed(0, "cramped_room")
    play_layout(IdleAgent(), partners, "cramped_room", 2, seed, [1, 2])
    assert all(np.array_equal(p.kept, p.seen) for p in partners)


def test_layout_batch_gives_every_game_one_slot():
    slots = game_slots(7, n_partners=5, n_games=3)
    assert sorted(slots.reshape(-1).tolist()) == list(range(30))


def test_layout_batch_puts_the_submission_in_seat_0_then_seat_1():
    slots = game_slots(7, n_partners=5, n_games=3)
    assert (slots[:, 0] < 15).all() and (slots[:, 1] >= 15).all()


def test_layout_batch_mixes_the_partners_games():
    slots = game_slots(7, n_partners=5, n_games=3)
    assert not all(np.array_equal(slots[k, 0], np.arange(3) + 3 * k) for k in range(5))


def test_submission_is_given_the_same_seed_and_first_observations_with_every_partner():
    from tests.fixtures.fake_partners import CirclingAgent

    Recorder.seen = []
    seed = game_seed(0, "cramped_room")
    for partner_id, partner in (("idle/cramped_room-v1", IdleAgent()), ("c", CirclingAgent(""))):
        play_pair(Recorder(), partner, "cramped_room", 3, seed, partner_seed(seed, partner_id))
    (n0, s0, obs0), (n1, s1, obs1) = Recorder.seen
    assert (n0, s0) == (n1, s1) and np.array_equal(obs0, obs1)


@pytest.fixture(scope="module")
def basic(tmp_path_factory, partners):
    """One small evaluation (three partners on cramped_room), then the same command again."""
    base = tmp_path_factory.mktemp("basic")
    config = _config(base, partners="*", json=str(base / "out" / "summary.json"))
    first = _run(config, partners)
    return {"config": config, "first": first, "rerun": _run(config, partners), "base": base}


def test_only_held_out_partners_are_evaluated(basic):
    assert {p.partner_id for p in basic["first"].pairs} == {
        "idle/cramped_room-v1",
        "random/cramped_room-v1",
        "circling/cramped_room-v1",
    }


def test_every_episode_is_stored_with_its_seat_and_seed(basic):
    df = _episodes(basic["config"].db)
    counts = df.groupby(["partner_id", "seat", "seed"]).size()
    assert counts.to_dict() == {
        (p, seat, game_seed(0, "cramped_room")): 3
        for p in ("circling/cramped_room-v1", "idle/cramped_room-v1", "random/cramped_room-v1")
        for seat in (0, 1)
    }


def test_summary_cell_means_are_the_stored_means(basic):
    df = _episodes(basic["config"].db)
    stored = df.groupby(["partner_id", "seat"])["return"].mean().to_dict()
    cells = basic["first"].summary["cells"]
    assert {(c["partner_id"], c["seat"]): c["mean"] for c in cells} == stored


def test_json_summary_is_written(basic):
    written = json.loads(Path(basic["config"].json).read_text())
    assert written == json.loads(json.dumps(basic["first"].summary))


def test_rerun_skips_every_finished_pair(basic):
    assert basic["rerun"].skipped == 3


def test_rerun_gives_the_same_summary(basic):
    assert basic["rerun"].summary == basic["first"].summary


def test_same_submission_and_seed_give_identical_episodes(basic, partners):
    again = replace(basic["config"], db=str(basic["base"] / "again.sqlite"), json=None)
    _run(again, partners)
    assert _episodes(again.db).equals(_episodes(basic["config"].db))


def test_two_workers_give_the_same_episodes_as_one(basic, partners):
    two = replace(basic["config"], db=str(basic["base"] / "two.sqlite"), json=None, workers=2)
    _run(two, partners)
    assert _episodes(two.db).equals(_episodes(basic["config"].db))


def test_workers_started_while_the_submission_loads_give_the_episodes_of_one(
    tmp_path, partners, monkeypatch
):
    from ahtbench.evaluate import run as evaluate_run

    started = []

    class Recorded(evaluate_run.WarmPool):
        def __init__(self, *args):
            started.append(args[2])  # the layouts it warms up
            super().__init__(*args)

    monkeypatch.setattr(evaluate_run, "WarmPool", Recorded)
    both = ("cramped_room", "coordination_ring")
    one = _config(tmp_path, name="one.sqlite", layouts=both, workers=1)
    two = replace(one, db=str(tmp_path / "two.sqlite"), workers=2)
    _run(one, partners)
    assert started == []
    _run(two, partners)
    assert started == [sorted(both)]
    assert _episodes(two.db).equals(_episodes(one.db))
    _run(two, partners)  # every run stored: no worker is worth starting
    assert started == [sorted(both)]


def _reference_tasks_on_both_fake_layouts(partners):
    from ahtbench.evaluate import Pair, Task
    from ahtbench.sandbox import Limits

    return [
        Task(
            tuple(
                Pair(s.id, s.category, layout, 2, game_seed(0, layout))
                for s in partners.held_out((layout,))
            ),
            CHEAP_REFERENCES[0],
            FAKE,
            Limits(),
        )
        for layout in ("cramped_room", "coordination_ring")
    ]


def test_worker_processes_give_the_outcomes_of_this_process(partners):
    from ahtbench.evaluate import play_tasks

    tasks = _reference_tasks_on_both_fake_layouts(partners)
    pool = dict(play_tasks(tasks, 2))  # no players given: every task goes to the pool
    here = dict(play_tasks(tasks, 1))
    assert all(
        np.array_equal(a.returns, b.returns)
        for t in tasks
        for a, b in zip(pool[t].pairs, here[t].pairs, strict=True)
    )


def test_tasks_go_longest_first_and_keep_their_order_among_equals(partners):
    from ahtbench.evaluate.workers import longest_first

    small, big = _reference_tasks_on_both_fake_layouts(partners)  # 5x4 and 5x5 cells
    assert longest_first([small, big, small]) == [big, small, small]


def test_with_two_workers_this_process_plays_layouts_too(partners):
    from ahtbench.evaluate import play_tasks
    from ahtbench.evaluate.workers import _Players

    class Counting(_Players):
        def __init__(self):
            super().__init__()
            self.played = []

        def play(self, task):
            self.played.append(task.layout)
            return super().play(task)

    tasks = _reference_tasks_on_both_fake_layouts(partners)
    here = Counting()
    assert len(dict(play_tasks(tasks, 2, here))) == 2 and here.played


def test_another_seed_records_other_run_seeds(basic, partners):
    other = replace(basic["config"], db=str(basic["base"] / "seed1.sqlite"), json=None, seed=1)
    _run(other, partners)
    assert not set(_episodes(other.db)["seed"]) & set(_episodes(basic["config"].db)["seed"])


def test_a_deterministic_pair_does_not_depend_on_which_other_pairs_are_evaluated(basic, partners):
    # A submission whose action in a game depends only on that game: a pair's numbers are the
    # same in any batch (a stochastic one drawing from one stream over its batch is not).
    agent = basic["base"] / "obs_hash_agent.py"
    agent.write_text(OBS_HASH_AGENT_FILE)
    config = replace(basic["config"], path=str(agent), json=None)
    alone = replace(config, db=str(basic["base"] / "alone.sqlite"), partners="random*")
    _run(config, partners)
    _run(alone, partners)
    together = _episodes(config.db, "obs_hash_agent")
    together = together[together["partner_id"] == "random/cramped_room-v1"].reset_index(drop=True)
    assert _episodes(alone.db, "obs_hash_agent").equals(together)


def test_reference_runs_once_per_results_file(basic, partners, tmp_path):
    idle = tmp_path / "idle_agent.py"
    idle.write_text("from ahtbench.agent import IdleAgent as make_agent\n")
    _run(replace(basic["config"], path=str(idle), json=None), partners)
    with Store(basic["config"].db) as s:
        runs = s.runs().merge(s.submissions(), left_on="submission_id", right_on="id")
    assert (runs["name"] == "reference:circling").sum() == 6  # 3 partners x 2 seats


def test_results_of_the_pair_by_pair_version_are_not_resumed(basic, partners, monkeypatch):
    # 0.1.0 played pair by pair; a stochastic submission's numbers differ in a layout batch.
    from ahtbench.evaluate import run

    old = replace(basic["config"], db=str(basic["base"] / "old.sqlite"), json=None)
    monkeypatch.setattr(run, "__version__", "0.1.0")
    _run(old, partners)
    monkeypatch.undo()
    assert _run(old, partners).skipped == 0


def test_a_reference_pair_does_not_depend_on_which_partners_lacked_a_reference(tmp_path, partners):
    # A random reference draws from one stream over what it plays: it plays each partner alone.
    refs = (Reference("reference:random", "ahtbench.agent:RandomAgent"),)
    together, alone = (_config(tmp_path, name=f"{n}.sqlite", workers=1) for n in ("all", "one"))
    evaluate(replace(together, partners="*"), partners, references=refs)
    evaluate(replace(alone, partners="random*"), partners, references=refs)
    mine = _episodes(together.db, "reference:random")
    mine = mine[mine["partner_id"] == "random/cramped_room-v1"].reset_index(drop=True)
    assert len(mine) == 2 * DEFAULT_EPISODES
    assert mine.equals(_episodes(alone.db, "reference:random"))


def test_partner_glob_matching_nothing_is_a_user_error(tmp_path, partners):
    with pytest.raises(UserError, match="no held-out partner on cramped_room matches 'zzz\\*'"):
        _run(_config(tmp_path, partners="zzz*"), partners)


def test_layout_outside_a_given_registry_is_a_user_error(tmp_path, partners, monkeypatch):
    # a grid file gets its own partner set (docs/kitchens.md), but not from a registry that is
    # passed in and knows nothing of it
    monkeypatch.setenv("AHTBENCH_CACHE", str(tmp_path / "cache"))
    grid = tmp_path / "kitchen.layout"
    grid.write_text("XXPXX\nO1 2O\nX   X\nXDXSX\n")
    with pytest.raises(UserError, match="no held-out partner on kitchen_[0-9a-f]{8}"):
        _run(_config(tmp_path, layouts=(str(grid),)), partners)


def test_chef_submission_reproduces_the_chef_reference(tmp_path, partners):
    config = _config(
        tmp_path,
        path=str(EXAMPLES / "chef_agent.py"),
        partners="idle*",
        episodes=DEFAULT_EPISODES,
    )
    ev = evaluate(config, partners)  # the built-in reference: the scripted chef
    assert ev.summary["tasks"][0]["normalized"] == 1.0


def test_checkpoint_is_evaluated_on_its_own_layout(tmp_path, partners):
    ckpt = EXAMPLES / "checkpoints" / "coordination_ring.pt"
    ev = _run(_config(tmp_path, path=str(ckpt), layouts=None, partners="idle*"), partners)
    assert ev.layouts == ("coordination_ring",)


def test_changed_checkpoint_behind_an_agent_file_is_a_new_submission(tmp_path, partners):
    ckpt = tmp_path / "w.bin"
    agent = tmp_path / "agent.py"
    agent.write_text(
        "from ahtbench.agent import IdleAgent\n"
        "def make_agent(layout):\n"
        f"    open({str(ckpt)!r}, 'rb').read()\n"
        "    return IdleAgent()\n"
    )
    ids = []
    for content in (b"one", b"two"):
        ckpt.write_bytes(content)
        ids.append(
            _run(_config(tmp_path, path=str(agent), partners="idle*"), partners).submission_id
        )
    assert ids[0] != ids[1]


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(["evaluate", *argv])
    return code, out.getvalue(), err.getvalue()


def test_cli_evaluates_the_random_example_with_the_real_registry(tmp_path):
    code, out, err = _cli(
        [
            str(EXAMPLES / "random_agent.py"),
            *("--layouts", "cramped_room", "--partners", "idle/*", "--episodes", "2"),
            *("--db", str(tmp_path / "r.sqlite")),
        ]
    )
    assert code == 0 and "random_agent: 2 runs played" in out, err


def test_cli_stores_an_agent_seed_as_a_submission_of_its_own(tmp_path):
    agent = tmp_path / "seeded.py"
    agent.write_text(
        "from ahtbench.agent import RandomAgent\n"
        "def make_agent(layout, seed=0):\n"
        "    return RandomAgent(layout)\n"
    )
    args = [str(agent), "--layouts", "cramped_room", "--partners", "idle/*", "--episodes", "1"]
    args += ["--db", str(tmp_path / "r.sqlite")]
    for extra in ([], ["--agent-seed", "1"]):
        code, out, err = _cli([*args, *extra])
        assert code == 0, err
    assert "seeded seed 1: 2 runs played" in out
    with Store(tmp_path / "r.sqlite") as s:
        rows = s.submissions()
    mine = rows[rows["name"].isin(["seeded", "seeded seed 1"])]
    assert len(mine) == 2 and mine["fingerprint"].nunique() == 2


def test_cli_refuses_an_agent_seed_the_file_cannot_take_in_one_line(tmp_path):
    code, out, err = _cli(
        [str(EXAMPLES / "random_agent.py"), "--agent-seed", "1", "--db", str(tmp_path / "r.db")]
    )
    assert code == 2 and "takes no --agent-seed" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_cli_full_evaluation_of_the_random_example(tmp_path):
    code, out, err = _cli([str(EXAMPLES / "random_agent.py"), "--db", str(tmp_path / "r.sqlite")])
    assert code == 0 and "runs played" in out, err


def test_results_of_older_reference_code_are_not_used(tmp_path, partners, monkeypatch):
    module = tmp_path / "ref_module_for_test.py"
    module.write_text("from ahtbench.agent import IdleAgent as Ref\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    refs = (Reference("reference:tmp", "ref_module_for_test:Ref"),)
    config = _config(tmp_path, partners="idle*")
    evaluate(config, partners, references=refs)
    module.write_text("from ahtbench.agent import IdleAgent as Ref  # changed\n")
    evaluate(replace(config, name="again"), partners, references=refs)
    with Store(config.db) as s:
        assert (s.submissions()["name"] == "reference:tmp").sum() == 2


# -- kill -9 in the middle of an evaluation --------------------------------------------------


KILL_CONFIG = dict(layouts=None, partners="*", episodes=10)


def _evaluate_in_subprocess(db: Path) -> subprocess.Popen:
    script = (
        "from ahtbench.evaluate import EvalConfig, PartnerSet, Reference, evaluate\n"
        f"refs = (Reference('reference:circling', '{FAKE}:CirclingAgent'),)\n"
        f"config = EvalConfig(path={str(EXAMPLES / 'random_agent.py')!r}, db={str(db)!r}, "
        f"layouts=None, partners='*', episodes={KILL_CONFIG['episodes']}, workers=1)\n"
        f"evaluate(config, PartnerSet('{FAKE}'), references=refs)\n"
    )
    return subprocess.Popen([sys.executable, "-c", script], cwd=REPO)


def _finished_runs(db: Path, name: str = "random_agent") -> int:
    """Finished runs of the submission `name` (the reference runs are played first)."""
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute(
                "SELECT COUNT(*) FROM runs r JOIN submissions s ON r.submission_id = s.id "
                "WHERE r.status = 'done' AND s.name = ?",
                (name,),
            ).fetchone()[0]
        finally:
            con.close()
    except sqlite3.OperationalError:  # not created yet
        return 0


def test_ctrl_c_says_how_many_runs_are_kept_in_one_line(tmp_path):
    db = tmp_path / "r.sqlite"
    script = (
        "import functools, sys\n"
        "from ahtbench import cli\n"
        "from ahtbench.commands import evaluate as command\n"
        "from ahtbench.evaluate import Reference\n"
        f"refs = (Reference('reference:circling', '{FAKE}:CirclingAgent'),)\n"
        "command.evaluate = functools.partial(command.evaluate, references=refs)\n"
        f"sys.exit(cli.main(['evaluate', {str(EXAMPLES / 'random_agent.py')!r}, '--db', "
        f"{str(db)!r}, '--registry', '{FAKE}', '--partners', '*', '--episodes', "
        f"'{KILL_CONFIG['episodes']}', '--workers', '1']))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], cwd=REPO, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while _finished_runs(db) < 2:  # one layout stored, the others still to come
        assert proc.poll() is None and time.monotonic() < deadline, "evaluation ended too soon"
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=60)[1]
    kept = _finished_runs(db)
    line = err.strip().splitlines()[-1]
    assert (proc.returncode, "Traceback" in err) == (130, False), err
    assert line == f"interrupted; {kept} finished runs are kept in {db}, rerun to resume", err


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    base = tmp_path_factory.mktemp("kill9")
    partners = PartnerSet(FAKE)
    killed = base / "killed.sqlite"
    proc = _evaluate_in_subprocess(killed)
    deadline = time.monotonic() + 120
    while _finished_runs(killed) < 2:  # one layout stored, the other still to come
        assert proc.poll() is None and time.monotonic() < deadline, "evaluation ended too soon"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with Store(killed) as s:
        integrity, runs_after_kill = s.integrity(), len(s.runs())
    config = _config(base, name="killed.sqlite", **KILL_CONFIG)
    resumed = _run(config, partners)
    clean = _run(replace(config, db=str(base / "clean.sqlite")), partners)
    return {
        "integrity": integrity,
        "runs_after_kill": runs_after_kill,
        "resumed": resumed,
        "clean": clean,
        "killed_db": killed,
        "clean_db": base / "clean.sqlite",
    }


def test_store_passes_integrity_check_after_kill_9(killed_and_resumed):
    assert killed_and_resumed["integrity"] == "ok"


def test_kill_9_leaves_only_whole_pairs(killed_and_resumed):
    assert killed_and_resumed["runs_after_kill"] % 2 == 0


def test_rerun_after_kill_9_skips_the_stored_pairs(killed_and_resumed):
    assert killed_and_resumed["resumed"].skipped >= 1


def test_rerun_after_kill_9_gives_the_numbers_of_an_uninterrupted_run(killed_and_resumed):
    k = killed_and_resumed
    assert k["resumed"].summary["overall"] == k["clean"].summary["overall"] and _episodes(
        k["killed_db"]
    ).equals(_episodes(k["clean_db"]))


# -- reference runs shipped in the bundled results file --------------------------------------


@pytest.fixture
def bundled(tmp_path, partners, monkeypatch):
    """A 'bundled' results file holding the cheap references' runs, in place of the real one."""
    from ahtbench.evaluate import shipped

    config = _config(tmp_path, name="bundled.sqlite", workers=1)
    ev = _run(config, partners)
    monkeypatch.setattr(shipped, "BUNDLED_RESULTS", Path(config.db))
    return ev


def test_first_evaluation_copies_the_shipped_reference_runs_instead_of_computing_them(
    bundled, tmp_path, partners, monkeypatch
):
    def refuse(self, layout):
        raise AssertionError(f"{self.name} was computed, not copied")

    monkeypatch.setattr(Reference, "make", refuse)
    fresh = _run(_config(tmp_path, name="fresh.sqlite", workers=1), partners)
    assert fresh.summary["tasks"] == bundled.summary["tasks"]


def test_copied_reference_episodes_equal_the_shipped_ones(bundled, tmp_path, partners):
    fresh = _config(tmp_path, name="fresh.sqlite", workers=1)
    _run(fresh, partners)
    for name in ("reference:circling", "reference:floor"):
        copied, shipped = _episodes(fresh.db, name), _episodes(bundled.config.db, name)
        assert len(copied) == 2 * 2 * DEFAULT_EPISODES and copied.equals(shipped)


def test_shipped_runs_of_another_partner_set_are_not_copied(bundled, tmp_path):
    from ahtbench.evaluate.shipped import import_shipped

    pairs = [p for p in bundled.pairs]
    reference_pairs = [replace(p, episodes=DEFAULT_EPISODES) for p in pairs]
    with Store(tmp_path / "fresh.sqlite") as store:
        left = import_shipped(store, CHEAP_REFERENCES[0], "another-version", reference_pairs)
        assert left == reference_pairs and store.runs().empty


def test_default_workers_leave_two_cores_to_a_worker_with_a_sandboxed_submission(monkeypatch):
    from ahtbench.evaluate import config as eval_config

    for cores, n_tasks, sandboxed, expected in [
        (2, 5, True, 1),
        (2, 5, False, 2),
        (1, 5, True, 1),
        (16, 5, True, 5),
        (16, 3, False, 3),
        (7, 5, True, 3),
    ]:
        monkeypatch.setattr(eval_config, "available_cores", lambda cores=cores: cores)
        assert eval_config.default_workers(n_tasks, sandboxed) == expected, (cores, n_tasks)
