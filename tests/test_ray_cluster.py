"""The ray backend on a 2-node Ray cluster on loopback (two raylets of one CPU each, Ray's own
multi-node test cluster): `evaluate` and `train-reference` give the local backend's numbers and
checkpoint bytes; a worker node that dies mid-evaluation and a driver killed mid-run both end
with the same numbers. The cluster is always stopped, even when a test fails."""

from __future__ import annotations

import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ray = pytest.importorskip(
    "ray",
    reason="Ray is not installed here: pip install -e '.[ray]' (the README's test command does)",
)
from ray.cluster_utils import Cluster  # noqa: E402

from ahtbench.backends import LOCAL, BackendChoice  # noqa: E402
from ahtbench.evaluate import EvalConfig, Progress, Reference, evaluate  # noqa: E402
from tests.stored_episodes import episode_rows  # noqa: E402

pytestmark = pytest.mark.ray

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "agents" / "examples"
REGISTRY = "tests.fixtures.ray_partners"
CHEAP_REFERENCES = (Reference("reference:circling", "tests.fixtures.fake_partners:CirclingAgent"),)
TWO_LAYOUTS = ("cramped_room", "coordination_ring")
ALL_LAYOUTS = ("cramped_room", "coordination_ring", "forced_coordination", "asymmetric_advantages")


@dataclass
class LoopbackCluster:
    cluster: Cluster
    worker: object  # the second raylet's node
    markers: Path
    shipped: Path

    @property
    def ray(self) -> BackendChoice:
        return BackendChoice("ray", self.cluster.address)


@pytest.fixture(scope="module")
def loopback(tmp_path_factory):
    root = tmp_path_factory.mktemp("ray")
    markers, shipped = root / "markers", root / "shipped"
    markers.mkdir()
    with pytest.MonkeyPatch.context() as env:
        # Raylets and their workers inherit these: markers show where layouts run, bundles
        # land in a folder of this test, and population caches are the cluster's own.
        env.setenv("AHTBENCH_TEST_MARKERS", str(markers))
        env.setenv("AHTBENCH_SHIPPED", str(shipped))
        env.setenv("AHTBENCH_CACHE", str(root / "cache"))
        env.setenv("AHTBENCH_TEST_STEP_S", "0.002")
        cluster = Cluster(
            initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False}
        )
        try:
            worker = cluster.add_node(num_cpus=1)
            cluster.wait_for_nodes()
            yield LoopbackCluster(cluster, worker, markers, shipped)
        finally:
            ray.shutdown()  # a test that failed mid-run may have left this process connected
            cluster.shutdown()


def _submission(tmp_path: Path) -> Path:
    """A copy of the bundled MLP example (agent file + the checkpoints it opens)."""
    folder = tmp_path / "submission"
    folder.mkdir()
    shutil.copy(EXAMPLES / "torch_policy_agent.py", folder)
    shutil.copytree(EXAMPLES / "checkpoints", folder / "checkpoints")
    return folder / "torch_policy_agent.py"


def _config(path: Path, db: Path, layouts, backend: BackendChoice = LOCAL, **kw) -> EvalConfig:
    return EvalConfig(
        path=str(path),
        layouts=layouts,
        episodes=2,
        db=str(db),
        registry=REGISTRY,
        workers=2,  # local processes, or the CPUs of the two nodes
        backend=backend.name,
        address=backend.address,
        **kw,
    )


def _episodes(db: Path) -> list[tuple]:
    """Every stored episode of every submission, without timings."""
    return sorted(
        episode_rows(
            db,
            "SELECT s.name, r.partner_id, r.layout, r.seat, r.seed, r.status, e.data "
            "FROM run_episodes e JOIN runs r ON r.id = e.run_id "
            "JOIN submissions s ON s.id = r.submission_id",
        )
    )


@pytest.fixture(scope="module")
def local_results(tmp_path_factory):
    """The local backend's results for the submission on all four layouts."""
    tmp = tmp_path_factory.mktemp("local")
    db = tmp / "local.sqlite"
    evaluate(_config(_submission(tmp), db, ALL_LAYOUTS), references=CHEAP_REFERENCES)
    return _episodes(db)


def test_evaluate_on_ray_equals_local_without_the_driver_files(loopback, local_results, tmp_path):
    path = _submission(tmp_path)
    gone = tmp_path / "moved-away"

    def hide_submission(total: int) -> None:
        # Called once the driver has loaded the submission and before any layout is played:
        # from here on only the copies shipped through the object store exist.
        path.parent.rename(gone)

    db = tmp_path / "ray.sqlite"
    evaluate(
        _config(path, db, TWO_LAYOUTS, loopback.ray),
        references=CHEAP_REFERENCES,
        progress=Progress(start=hide_submission),
    )
    assert gone.is_dir() and not path.exists()
    played = _episodes(db)
    assert played and played == [e for e in local_results if e[2] in TWO_LAYOUTS]
    assert any(loopback.shipped.iterdir()), "workers played from shipped copies"
    assert not ray.is_initialized(), "the backend closed this process's connection"


def test_declared_files_in_an_allowed_folder_play_on_ray_from_the_workers_copy(
    loopback, local_results, tmp_path
):
    # The checkpoints lie beside the submission's folder: declared, and allowed on the driver
    # with --allow-path; each worker checks the same rule against its copy of them.
    path = _submission(tmp_path)
    (path.parent / "checkpoints").rename(tmp_path / "weights")
    source = path.read_text().replace(
        'Path(__file__).resolve().parent / "checkpoints"',
        'Path(__file__).resolve().parent.parent / "weights"',
    )
    path.write_text('AHTBENCH_FILES = ["../weights"]\n' + source)
    gone = tmp_path / "moved-away"
    db = tmp_path / "ray.sqlite"
    evaluate(
        _config(path, db, TWO_LAYOUTS, loopback.ray, allow_path=(str(tmp_path / "weights"),)),
        references=CHEAP_REFERENCES,
        progress=Progress(start=lambda total: (tmp_path / "weights").rename(gone)),
    )
    played = [e[1:] for e in _episodes(db) if e[0] != "reference:circling"]
    expected = [
        e[1:] for e in local_results if e[2] in TWO_LAYOUTS and e[0] != "reference:circling"
    ]
    assert played and played == expected


class _Interrupted(Exception):
    pass


def _interrupted_population_run(
    out: Path, group: list[int], after_update: int, budget=None
) -> None:
    """What a driver killed mid-run leaves: the resume file of a population group (of the
    smoke budget unless given), where `train-reference` keeps it, saved after `after_update`
    updates."""
    from ahtbench.train import population, runs
    from ahtbench.train.entries import BUDGETS
    from ahtbench.train.ppo import train

    def stop(row: dict) -> None:
        if row["update"] == after_update:
            raise _Interrupted

    resume = population.group_resume_file(out, group)
    with pytest.raises(_Interrupted):
        train(
            runs.run_config("cramped_room", budget or BUDGETS["smoke"], "sp_steps"),
            members=len(group),
            gammas=[runs.gamma_of(s) for s in group],
            seeds=group,
            resume_file=resume,
            save_every_s=0.0,
            on_update=stop,
            snapshots=population.POPULATION_SNAPSHOTS,  # as train_self_play runs it
        )
    assert resume.is_file()


def _trained_checkpoints(out: Path, backend: BackendChoice, entries: list[str], progress=None):
    """Train `entries` on cramped_room at the smoke budget, seed 0, one torch thread per task;
    returns every checkpoint written, by path under `out`, with its sha256."""
    from ahtbench.backends.training import train_reference
    from ahtbench.hashing import sha256_file
    from ahtbench.train.entries import BUDGETS

    train_reference(
        ["cramped_room"],
        entries,
        BUDGETS["smoke"],
        out,
        progress=progress,
        workers=1 if backend.is_local else 2,
        threads=1,
        training_seeds=[0],
        backend=backend,
    )
    return {str(p.relative_to(out)): sha256_file(p) for p in sorted(out.rglob("*.pt"))}


@pytest.fixture
def one_torch_thread():
    """The driver's torch on one thread, as the tasks are, so local and Ray runs agree."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_train_reference_on_ray_writes_the_local_checkpoint_bytes_and_resumes(
    loopback, tmp_path, monkeypatch, one_torch_thread
):
    rows: list[tuple] = []
    entries = ["sp", "br8", "br-hgamma"]  # population groups of 8 and 3, two best responses

    def progress(task, total, row):
        rows.append((task, row["update"]))

    with monkeypatch.context() as local_env:  # a cache of its own: nothing restored from it
        local_env.setenv("AHTBENCH_CACHE", str(tmp_path / "local-cache"))
        local = _trained_checkpoints(tmp_path / "local", LOCAL, entries, progress)
    # The Ray run finds the group of 3 half trained by a driver that died.
    _interrupted_population_run(
        tmp_path / "ray" / "cramped_room" / "population", [100, 101, 102], 2
    )
    rows.clear()
    on_ray = _trained_checkpoints(tmp_path / "ray", loopback.ray, entries, progress)
    assert len(local) == 11 * 3 + 3  # each population agent with its init and half checkpoints
    assert on_ray == local
    resumed = [update for task, update in rows if "100-102" in task]
    assert resumed and resumed[0] == 3, "the group went on from its resume file (update 3 of 4)"


def test_ppo_bc_and_fcp_train_on_ray_to_the_local_bytes(
    loopback, tmp_path, monkeypatch, one_torch_thread
):
    """Entries of any train-visible partners: the BC human (registered, not shipped) and FCP's
    population checkpoints at three points (shipped with the agents)."""
    with monkeypatch.context() as local_env:
        local_env.setenv("AHTBENCH_CACHE", str(tmp_path / "local-cache"))
        local = _trained_checkpoints(tmp_path / "local", LOCAL, ["ppo-bc", "fcp"])
    on_ray = _trained_checkpoints(tmp_path / "ray", loopback.ray, ["ppo-bc", "fcp"])
    assert {"cramped_room/ppo-bc.pt", "cramped_room/fcp.pt"} <= set(local)
    assert on_ray == local


def test_resumed_training_tasks_never_run_more_at_once_than_the_cluster_has_cpus(
    loopback, tmp_path, monkeypatch
):
    """Three population groups go on from resume files, on the cluster's two CPUs. A task
    that fetched its resume file with `ray.get` lent its CPU to the next task while it waited,
    so all three ran at once."""
    from ahtbench.backends.training import train_reference
    from ahtbench.train import runs
    from ahtbench.train.entries import Budget

    budget = Budget("ray-test", sp_steps=24 * 32 * 16, br_steps=32 * 16, games=32, rollout_steps=16)
    monkeypatch.setenv("AHTBENCH_RESUME_EVERY_S", "0")  # a resume file after every update
    folder = tmp_path / "ray" / "cramped_room" / "population"
    for group in (list(range(8)), list(range(8, 16)), [100, 101, 102]):
        _interrupted_population_run(folder, group, 2, budget)
    driver_dir = runs.work_dir(folder)
    most, stop = [0], threading.Event()

    def count_running_tasks() -> None:
        # A task's own resume file lives in its scratch work dir while it trains.
        while not stop.is_set():
            running = [
                d
                for d in driver_dir.parent.iterdir()
                if d != driver_dir and any(d.glob("population-*.resume.pt"))
            ]
            most[0] = max(most[0], len(running))
            time.sleep(0.005)

    watcher = threading.Thread(target=count_running_tasks, daemon=True)
    watcher.start()
    try:
        train_reference(
            ["cramped_room"],
            ["br16", "br-hgamma"],  # population groups 0-7, 8-15 and 100-102
            budget,
            tmp_path / "ray",
            workers=2,
            threads=1,
            training_seeds=[0],
            backend=loopback.ray,
        )
    finally:
        stop.set()
        watcher.join(5)
    assert most[0] == 2, f"{most[0]} population groups trained at once on 2 CPUs"


def test_a_best_response_starts_once_its_own_partners_are_trained(loopback, tmp_path):
    """BR(H_gamma) plays only the low-gamma agents 100-102: it starts when their group of 3
    is in, while the group of 8 that BR(8) needs still trains on the other CPU."""
    from ahtbench.backends.training import train_reference
    from ahtbench.train.entries import Budget

    # The group of 8 trains long enough that the group of 3 and BR(H_gamma) fit in it even when
    # the other node's Ray worker starts seconds late (a cold start on a loaded machine).
    budget = Budget(
        "ray-test", sp_steps=120 * 32 * 16, br_steps=4 * 32 * 16, games=32, rollout_steps=16
    )
    rows: list[tuple[str, int]] = []
    train_reference(
        ["cramped_room"],
        ["br8", "br-hgamma"],  # population groups 0-7 and 100-102
        budget,
        tmp_path / "ray",
        progress=lambda task, total, row: rows.append((task, row["update"])),
        workers=2,
        threads=1,
        training_seeds=[0],
        backend=loopback.ray,
    )
    tasks = [task for task, _ in rows]
    first_gamma = next(i for i, t in enumerate(tasks) if "BR(H_gamma)" in t)
    last_of_eight = max(i for i, t in enumerate(tasks) if "seeds 0-7" in t)
    assert first_gamma < last_of_eight, "BR(H_gamma) waited for the agents of BR(8)"


def test_a_training_task_lost_with_its_node_resumes_on_the_other_node(
    loopback, tmp_path, monkeypatch
):
    """Two best responses train at once, one per node; the worker node dies once both have
    sent a resume file. Its best response is retried on the head node from that file, and
    every checkpoint has the local run's bytes. (The cluster gets a fresh second node.)"""
    import torch

    from ahtbench.backends.training import train_reference
    from ahtbench.hashing import sha256_file
    from ahtbench.train import runs
    from ahtbench.train.entries import Budget

    # best responses of 150 updates (seconds), so that they are still running when it dies
    budget = Budget(
        "ray-test", sp_steps=4 * 32 * 16, br_steps=150 * 32 * 16, games=32, rollout_steps=16
    )
    monkeypatch.setenv("AHTBENCH_RESUME_EVERY_S", "0")  # a resume file after every update
    rows: list[tuple] = []

    def train(out: Path, backend: BackendChoice) -> dict[str, str]:
        train_reference(
            ["cramped_room"],
            ["br-hspeed", "br-hgamma"],  # on a population of 4: seeds 0, 100, 101, 102
            budget,
            out,
            progress=lambda task, total, row: rows.append((task, row.get("attempt_start"))),
            workers=1 if backend.is_local else 2,
            threads=1,
            training_seeds=[0],
            backend=backend,
        )
        return {str(p.relative_to(out)): sha256_file(p) for p in sorted(out.rglob("*.pt"))}

    out = tmp_path / "ray"
    names = [f"{key}.resume.pt" for key in ("br-hspeed", "br-hgamma")]
    driver_dir = runs.work_dir(out / "cramped_room")  # where the driver keeps them
    killed = threading.Event()

    def both_running_with_a_resume_file_at_the_driver() -> bool:
        # A task's own resume file (in its scratch work dir) lives while the task runs; the
        # driver's copy exists once the relay has one, so a retry can go on from it.
        tasks_dirs = [d for d in driver_dir.parent.iterdir() if d != driver_dir]
        return all(
            (driver_dir / n).is_file() and any((d / n).is_file() for d in tasks_dirs) for n in names
        )

    def kill_worker_node_once_both_have_saved() -> None:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if driver_dir.is_dir() and both_running_with_a_resume_file_at_the_driver():
                loopback.cluster.remove_node(loopback.worker, allow_graceful=False)
                killed.set()
                return
            time.sleep(0.02)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with monkeypatch.context() as local_env:
            local_env.setenv("AHTBENCH_CACHE", str(tmp_path / "local-cache"))
            local = train(tmp_path / "local", LOCAL)
        rows.clear()
        killer = threading.Thread(target=kill_worker_node_once_both_have_saved, daemon=True)
        killer.start()
        on_ray = train(out, loopback.ray)
        killer.join(5)
    finally:
        torch.set_num_threads(threads)
        if killed.is_set():
            loopback.worker = loopback.cluster.add_node(num_cpus=1)
            loopback.cluster.wait_for_nodes()
    assert killed.is_set(), "both best responses were running when the node died"
    assert on_ray == local
    starts = {}
    for task, start in rows:
        starts.setdefault(task, set()).add(start)
    resumed = [t for t, s in starts.items() if len(s) > 1]
    assert len(resumed) == 1, f"one best response ran twice: {starts}"
    assert max(starts[resumed[0]]) > 0, "its second attempt went on from its resume file"


DRIVER = """
import sys
from ahtbench.evaluate import EvalConfig, Reference, evaluate
path, db, address = sys.argv[1:4]
evaluate(
    EvalConfig(path=path, layouts={layouts!r}, episodes=2, db=db, registry={registry!r},
               workers=2, backend="ray", address=address),
    references=(Reference("reference:circling", "tests.fixtures.fake_partners:CirclingAgent"),),
)
"""


def _stored_runs(db: Path, name: str = "torch_policy_agent") -> int:
    """Finished runs of the submission (not of the references) in `db`."""
    try:
        # read-only: never create the file before the driver does
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1)
        try:
            return con.execute(
                "SELECT count(*) FROM runs r JOIN submissions s ON s.id = r.submission_id "
                "WHERE s.name = ? AND r.status = 'done'",
                (name,),
            ).fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def test_a_killed_ray_driver_resumes_with_the_same_numbers(loopback, local_results, tmp_path):
    path = _submission(tmp_path)
    db = tmp_path / "ray.sqlite"
    script = DRIVER.format(layouts=ALL_LAYOUTS, registry=REGISTRY)
    driver = subprocess.Popen(
        [sys.executable, "-c", script, str(path), str(db), loopback.cluster.address],
        cwd=REPO,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while _stored_runs(db) == 0 and driver.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert driver.poll() is None, "the driver finished before it could be killed"
        os.killpg(driver.pid, signal.SIGKILL)
        driver.wait(10)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
    stored = _stored_runs(db)
    assert 0 < stored < 2 * len(ALL_LAYOUTS), "killed with some layouts stored, not all"

    rerun = evaluate(_config(path, db, ALL_LAYOUTS, loopback.ray), references=CHEAP_REFERENCES)
    assert rerun.skipped == stored // 2, "the rerun played only what was not stored"
    assert _episodes(db) == local_results


def test_partners_crossplay_on_ray_equals_local(loopback):
    from ahtbench import partners

    ids = ["chef/cramped_room-v1", "random/cramped_room-v1"]
    local = partners.crossplay("cramped_room", ids, episodes=2, seed=1)
    on_ray = partners.crossplay("cramped_room", ids, episodes=2, seed=1, backend=loopback.ray)
    assert len(local) == 4 and on_ray.equals(local)


def test_a_submission_failing_on_a_worker_stops_the_run_with_its_one_line_error(loopback, tmp_path):
    from ahtbench.submission import SubmissionError

    agent = tmp_path / "broken" / "broken_agent.py"
    agent.parent.mkdir()
    agent.write_text(
        "from ahtbench.agent import IdleAgent\n"
        "class Broken(IdleAgent):\n"
        "    def act(self, obs):\n"
        "        raise RuntimeError('kaput')\n"
        "def make_agent(layout):\n"
        "    return Broken()\n"
    )
    db = tmp_path / "ray.sqlite"
    with pytest.raises(SubmissionError, match="kaput") as err:
        evaluate(_config(agent, db, TWO_LAYOUTS, loopback.ray), references=CHEAP_REFERENCES)
    assert "\n" not in str(err.value)
    con = sqlite3.connect(db)
    try:
        failed = con.execute("SELECT count(*) FROM runs WHERE status = 'failed'").fetchone()[0]
    finally:
        con.close()
    assert failed >= 2, "the failed layout's runs are recorded as failed"
    assert not ray.is_initialized()


def test_a_worker_node_that_dies_mid_evaluation_leaves_the_same_numbers(
    loopback, local_results, tmp_path
):
    """Runs last: it takes the second node away."""
    from tests.fixtures.ray_partners import BARRIER

    worker_node = loopback.worker.node_id
    for marker in loopback.markers.iterdir():
        marker.unlink()
    # Without it, a slow start of the worker node's Ray worker lets the head's play both layouts.
    (loopback.markers / BARRIER).touch()
    killed = threading.Event()

    def kill_worker_node_once_it_plays() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if any(m.name.startswith(worker_node) for m in loopback.markers.iterdir()):
                loopback.cluster.remove_node(loopback.worker, allow_graceful=False)
                killed.set()
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_worker_node_once_it_plays, daemon=True)
    killer.start()
    db = tmp_path / "ray.sqlite"
    try:
        evaluate(
            _config(_submission(tmp_path), db, TWO_LAYOUTS, loopback.ray),
            references=CHEAP_REFERENCES,
        )
    finally:
        (loopback.markers / BARRIER).unlink()
    killer.join(5)
    played_on = sorted(m.name for m in loopback.markers.iterdir())
    assert killed.is_set(), f"the worker node {worker_node} played a layout: {played_on}"
    assert _episodes(db) == [e for e in local_results if e[2] in TWO_LAYOUTS]
