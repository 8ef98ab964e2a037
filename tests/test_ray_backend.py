"""The backend API without a cluster: choosing a backend, shipping files, the local pool, and
what `--backend ray` says where Ray is not installed."""

import builtins
import os
import sys

import pytest

from ahtbench import cli
from ahtbench.backends import (
    LOCAL,
    BackendChoice,
    map_in_order,
    open_backend,
)
from ahtbench.backends.files import FileBundle
from ahtbench.backends.ray_cluster import RAY_INSTALL_HINT
from ahtbench.errors import UserError


def _square(x: int) -> int:
    return x * x


def _fail(message: str) -> None:
    raise UserError(message)


def test_an_unknown_backend_is_refused():
    with pytest.raises(UserError, match="choose from local, ray"):
        BackendChoice("slurm")


def test_an_address_without_the_ray_backend_is_refused():
    with pytest.raises(UserError, match="--backend ray"):
        BackendChoice("local", "127.0.0.1:6379")


def test_map_in_order_keeps_the_order_of_the_calls_in_a_process_pool():
    calls = [(x,) for x in range(7)]
    assert list(map_in_order(LOCAL, 2, _square, calls)) == [x * x for x in range(7)]


def test_the_local_pool_returns_a_task_error_as_the_error_itself():
    with open_backend(LOCAL, 1) as backend:
        future = backend.submit(_fail, "bad input")
        with pytest.raises(UserError, match="bad input"):
            future.result()


def test_a_bundle_keeps_paths_relative_to_the_files_common_directory(tmp_path):
    agent = tmp_path / "sub" / "agent.py"
    weights = tmp_path / "sub" / "weights" / "w.bin"
    weights.parent.mkdir(parents=True)
    agent.write_text("print('hi')\n")
    weights.write_bytes(b"\x00\x01")
    bundle = FileBundle.of([agent, weights, agent, tmp_path / "missing.txt"])
    assert [rel for rel, _ in bundle.files] == ["agent.py", os.path.join("weights", "w.bin")]

    copy = bundle.materialize(tmp_path / "worker")
    assert bundle.local_path(agent, copy).read_text() == "print('hi')\n"
    assert bundle.local_path(weights, copy).read_bytes() == b"\x00\x01"
    assert copy.parent == tmp_path / "worker" and copy.name == bundle.digest


def test_a_bundle_is_written_once_per_machine(tmp_path):
    src = tmp_path / "a.txt"
    src.write_text("one")
    bundle = FileBundle.of([src])
    first = bundle.materialize(tmp_path / "worker")
    (first / "a.txt").write_text("changed by someone")  # a finished copy is never rewritten
    assert bundle.materialize(tmp_path / "worker") == first
    assert (first / "a.txt").read_text() == "changed by someone"
    assert [p.name for p in (tmp_path / "worker").iterdir()] == [bundle.digest]


def test_bundles_of_different_contents_have_different_digests(tmp_path):
    src = tmp_path / "a.txt"
    src.write_text("one")
    before = FileBundle.of([src]).digest
    src.write_text("two")
    assert FileBundle.of([src]).digest != before


def test_a_path_outside_the_bundle_is_refused(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "a.txt").write_text("x")
    bundle = FileBundle.of([tmp_path / "in" / "a.txt"])
    with pytest.raises(ValueError, match="not in this bundle"):
        bundle.local_path(tmp_path / "other.txt", tmp_path / "copy")


@pytest.fixture
def without_ray(monkeypatch):
    """Imports of ray fail, as where the extra is not installed."""
    real_import = builtins.__import__

    def refuse_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "ray", raising=False)
    monkeypatch.setattr(builtins, "__import__", refuse_ray)


def test_the_ray_backend_without_ray_says_how_to_install_it(without_ray):
    with pytest.raises(UserError) as err:
        open_backend(BackendChoice("ray"), 1)
    assert str(err.value) == RAY_INSTALL_HINT
    assert "pip install 'ahtbench[ray]'" in RAY_INSTALL_HINT


@pytest.mark.parametrize(
    "argv",
    [
        ["evaluate", "agents/examples/random_agent.py", "--layouts", "cramped_room"],
        ["partners", "crossplay", "--layout", "cramped_room", "--partners", "idle*"],
    ],
    ids=["evaluate", "partners-crossplay"],
)
def test_commands_with_backend_ray_and_no_ray_fail_in_one_line(argv, without_ray, tmp_path, capsys):
    extra = ["--db", str(tmp_path / "r.sqlite")] if argv[0] == "evaluate" else []
    assert cli.main([*argv, *extra, "--backend", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install 'ahtbench[ray]'" in err and len(err.splitlines()) <= 2  # rich may wrap


@pytest.mark.parametrize(
    "command",
    [
        ["evaluate"],
        ["leaderboard"],
        ["train-reference"],
        ["partners", "crossplay"],
    ],
    ids=lambda c: "-".join(c),
)
def test_every_command_that_farms_work_out_offers_backend_and_address(command, capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args([*command, "--help"])
    out = capsys.readouterr().out
    assert "--backend" in out and "--address" in out


def test_crossplay_in_a_process_pool_equals_crossplay_in_this_process():
    from ahtbench import partners

    ids = ["idle/cramped_room-v1", "random/cramped_room-v1"]
    here = partners.crossplay("cramped_room", ids, episodes=2, seed=3)
    pooled = partners.crossplay("cramped_room", ids, episodes=2, seed=3, workers=2)
    assert here.equals(pooled) and len(here) == 4


def test_leaderboard_refresh_hands_the_backend_to_every_evaluation(monkeypatch, tmp_path):
    import importlib

    from ahtbench import evaluate as ev

    # the module: the package exports a function of the same name
    refresh = importlib.import_module("ahtbench.leaderboard.refresh")
    seen = []
    monkeypatch.setattr(ev, "evaluate", lambda config, **kw: seen.append(config))
    monkeypatch.setattr(refresh, "compact", lambda db: None)
    plan = refresh.RefreshPlan(tuple((f"E{i}", tmp_path / f"e{i}.py") for i in range(2)))
    choice = BackendChoice("ray", "10.0.0.1:6379")
    refresh.refresh(plan, tmp_path / "r.sqlite", backend=choice)
    assert [(c.backend, c.address) for c in seen] == [("ray", "10.0.0.1:6379")] * 2


class _Call:
    def __init__(self, log: list, name: str) -> None:
        self.log, self.name = log, name

    def remote(self, *args) -> None:
        self.log.append((self.name, *args))


class _FakeRelay:
    """Records the calls a task makes on its `TrainingRelay` actor handle."""

    def __init__(self) -> None:
        self.log: list = []
        self.save_resume = _Call(self.log, "save")
        self.report = _Call(self.log, "report")


def test_the_relay_reporter_forwards_each_new_resume_file_once(tmp_path):
    from ahtbench.backends.training import _relay_reporter

    relay = _FakeRelay()
    resume = tmp_path / "run.resume.pt"
    on_update = _relay_reporter(relay, "k", resume, "task", 100)
    on_update({"update": 3})  # no resume file yet: progress only
    resume.write_bytes(b"state 1")
    on_update({"update": 4})
    on_update({"update": 5})  # the same file: not sent again
    assert [e for e in relay.log if e[0] == "save"] == [("save", "k", b"state 1")]
    # the attempt began after update 2 (it was resumed): every row it forwards says so
    assert relay.log[0] == ("report", "task", 100, {"update": 3, "attempt_start": 2})


def test_the_driver_keeps_relayed_resume_files_where_the_local_command_does(tmp_path):
    from ahtbench.backends.training import _relay_to_driver, _Run

    run = _Run("k", "cramped_room", tmp_path, tmp_path / "work" / "x.resume.pt")
    rows = []
    drained = ({"k": b"state"}, [("t", 1, {"u": 1})])
    _relay_to_driver(drained, {"k": run}, lambda *row: rows.append(row))
    assert run.resume_file.read_bytes() == b"state" and rows == [("t", 1, {"u": 1})]
    _relay_to_driver(({"k": None}, []), {"k": run}, None)  # removed by the task: gone here too
    assert not run.resume_file.exists()


def test_an_address_where_no_cluster_listens_fails_in_one_line_at_once():
    import socket

    pytest.importorskip("ray", reason="Ray is not installed here: pip install -e '.[ray]'")
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there now
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(UserError, match=f"no Ray cluster answers at 127.0.0.1:{port}"):
        open_backend(BackendChoice("ray", f"127.0.0.1:{port}"), 1)


def test_a_bad_resume_interval_is_one_clear_error(monkeypatch):
    from ahtbench.backends.training import RESUME_EVERY_ENV, resume_every_s

    monkeypatch.setenv(RESUME_EVERY_ENV, "soon")
    with pytest.raises(UserError, match="AHTBENCH_RESUME_EVERY_S must be a number"):
        resume_every_s()
    monkeypatch.setenv(RESUME_EVERY_ENV, "0.5")
    assert resume_every_s() == 0.5


def test_ray_without_an_address_uses_ray_address(monkeypatch):
    import socket

    pytest.importorskip("ray", reason="Ray is not installed here: pip install -e '.[ray]'")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
    with pytest.raises(UserError, match=f"no Ray cluster answers at 127.0.0.1:{port}"):
        open_backend(BackendChoice("ray"), 1)


@pytest.mark.ray
def test_ray_without_an_address_or_ray_address_starts_an_instance_of_workers_cpus(monkeypatch):
    ray = pytest.importorskip("ray", reason="Ray is not installed here: pip install -e '.[ray]'")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with open_backend(BackendChoice("ray"), 2) as backend:
        assert backend.slots == 2 and backend.address == "local"
        assert backend.submit(_square, 7, cpus=1).result() == 49
    assert not ray.is_initialized()
