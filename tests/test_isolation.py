"""Isolation levels: what a hostile submission reaches at each, and how a level is chosen.

The hostile cases and their checks are in tests/isolation_suite.py; under bwrap every case must
be contained. At the process level the suite documents what is and is not (the table in
docs/threat-model.md, printed by ``.venv/bin/python -m tests.isolation_suite``).
"""

from __future__ import annotations

import ast
import contextlib
import io
import json
import os
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ahtbench import cli
from ahtbench.errors import UserError
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.sandbox import Limits, Sandbox, isolation
from ahtbench.submission import SubmissionError, inspect_submission
from tests import doc_pages
from tests import isolation_suite as suite

pytestmark = pytest.mark.isolation

HAS_BWRAP = isolation.bwrap_problem() is None
needs_bwrap = pytest.mark.skipif(not HAS_BWRAP, reason=f"{isolation.bwrap_problem()}")
LEVELS = ["process", "bwrap"] if HAS_BWRAP else ["process"]
REPO = Path(__file__).resolve().parents[1]
CHECKS = list(suite.Outcome("", "", 0, "").checks)


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    return suite.run_suite(LEVELS, tmp_path_factory.mktemp("hostile"))


@pytest.fixture(scope="module")
def beyond_limits(tmp_path_factory):
    return suite.run_suite(LEVELS, tmp_path_factory.mktemp("limits"), suite.LIMIT_CASES)


@needs_bwrap
@pytest.mark.parametrize("check", CHECKS)
@pytest.mark.parametrize("case", suite.ATTACKS)
def test_bwrap_contains_hostile_submission(hostile, case, check):
    outcome = hostile[(case, "bwrap")]
    assert outcome.checks[check], (outcome.stderr, outcome.changed, outcome.survivors)


@needs_bwrap
@pytest.mark.parametrize("case", suite.LIMIT_CASES)
def test_bwrap_stops_a_submission_at_the_limits_it_cannot_choose(beyond_limits, case):
    outcome = beyond_limits[(case, "bwrap")]
    failed = [name for name, ok in outcome.checks.items() if not ok]
    assert failed == [], (outcome.stderr, outcome.changed, outcome.survivors)


@pytest.mark.parametrize("case", ["declare-absolute", "declare-dotdot", "declare-symlink"])
def test_declared_files_outside_the_folder_are_refused_at_process_level_too(beyond_limits, case):
    outcome = beyond_limits[(case, "process")]
    assert (outcome.code, outcome.one_line, outcome.checks["never imported"]) == (2, True, True)


@pytest.mark.parametrize("case", suite.ATTACKS)
def test_hostile_submission_fails_with_exit_2_and_one_line_at_process_level(hostile, case):
    outcome = hostile[(case, "process")]
    assert (outcome.code, outcome.one_line) == (2, True), outcome.stderr


@pytest.mark.parametrize(
    "case", ["fork-bomb", "daemon-new-group", "setsid-double-fork", "spin-while-thread-prints"]
)
def test_process_level_leaves_no_process_of_the_submission_alive(hostile, case):
    assert hostile[(case, "process")].no_survivors


@pytest.mark.parametrize("case", ["write-results", "write-home", "write-project"])
def test_process_level_does_not_keep_a_submission_from_files(hostile, case):
    # What the table in docs/threat-model.md says: only bwrap protects files. If this starts to
    # hold, the table (and the threat model) are out of date.
    assert not hostile[(case, "process")].files_unchanged


def test_isolation_table_lists_every_case_at_every_level(hostile):
    table = suite.markdown_table(hostile, LEVELS)
    assert len(table.splitlines()) == 2 + len(suite.ATTACKS)
    assert all(f"`--isolation {level}`" in table.splitlines()[0] for level in LEVELS)


@pytest.mark.skipif(
    not (HAS_BWRAP and os.geteuid() == 0 and not Path("/proc/sys/kernel/yama").exists()),
    reason="the threat model's table documents a run as root, with bubblewrap and without Yama",
)
def test_documented_isolation_table_is_this_run(hostile):
    found = doc_pages.blocks("isolation-table")
    assert doc_pages.DOCS / "threat-model.md" in found
    for block in found.values():
        assert block.strip() == suite.markdown_table(hostile, LEVELS)


@pytest.mark.skipif(
    not (HAS_BWRAP and os.geteuid() == 0 and Path("/sys/fs/cgroup/pids").is_dir()),
    reason="the threat model's table documents a run as root, with bubblewrap and a pids cgroup",
)
def test_threat_model_limits_table_is_this_run(beyond_limits):
    page = (REPO / "docs" / "threat-model.md").read_text()
    start = page.index("<!-- limits-table:start -->\n") + len("<!-- limits-table:start -->\n")
    end = page.index("<!-- limits-table:end -->")
    table = suite.markdown_table(beyond_limits, LEVELS, suite.LIMIT_CASES)
    assert page[start:end].strip() == table


# -- choosing a level ----------------------------------------------------------------------------


def _without_bwrap(monkeypatch):
    monkeypatch.setattr(isolation, "bwrap_problem", lambda: "bubblewrap (bwrap) is not installed")


def test_auto_falls_back_to_process_with_a_warning_without_bwrap(monkeypatch):
    _without_bwrap(monkeypatch)
    level, warning = isolation.resolve("auto")
    assert (level, "is not installed" in warning) == ("process", True)


@needs_bwrap
def test_auto_picks_bwrap_where_it_works():
    assert isolation.resolve("auto") == ("bwrap", None)


def test_explicit_bwrap_without_bwrap_is_a_user_error(monkeypatch):
    _without_bwrap(monkeypatch)
    with pytest.raises(UserError, match="--isolation bwrap: bubblewrap"):
        isolation.resolve("bwrap")


def test_unknown_level_is_a_user_error():
    with pytest.raises(UserError, match="choose one of none, process, bwrap"):
        isolation.resolve("docker")


def _evaluate(argv):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        code = cli.main(["evaluate", *argv])
    return code, out.getvalue(), err.getvalue()


EVAL_ARGS = [*suite.ARGS]


def test_explicit_bwrap_without_bwrap_fails_on_the_command_line_with_one_line(
    monkeypatch, tmp_path
):
    _without_bwrap(monkeypatch)
    agent = str(REPO / "agents" / "examples" / "random_agent.py")
    code, _, err = _evaluate(
        [agent, "--db", str(tmp_path / "r.sqlite"), *EVAL_ARGS, "--isolation", "bwrap"]
    )
    assert (code, len(err.strip().splitlines()), "--isolation bwrap" in err) == (2, 1, True), err


@pytest.mark.parametrize("level", LEVELS + ["none"])
def test_evaluate_records_the_level_that_ran(tmp_path, level):
    agent = str(REPO / "agents" / "examples" / "random_agent.py")
    summary = tmp_path / "s.json"
    code, out, _ = _evaluate(
        [
            agent,
            "--db",
            str(tmp_path / "r.sqlite"),
            *EVAL_ARGS,
            "--isolation",
            level,
            "--json",
            str(summary),
        ]
    )
    assert (code, json.loads(summary.read_text())["isolation"], f"isolation {level}" in out) == (
        0,
        level,
        True,
    )


def test_auto_without_bwrap_warns_in_one_line_and_records_process(monkeypatch, tmp_path):
    _without_bwrap(monkeypatch)
    agent = str(REPO / "agents" / "examples" / "random_agent.py")
    summary = tmp_path / "s.json"
    code, _, err = _evaluate(
        [agent, "--db", str(tmp_path / "r.sqlite"), *EVAL_ARGS, "--json", str(summary)]
    )
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert (code, len(warnings), json.loads(summary.read_text())["isolation"]) == (0, 1, "process")


# -- what a submission sees ----------------------------------------------------------------------


def _obs(n=2):
    return observe(engine.reset(get_layout("cramped_room"), n, 0))[0]


def _reporting_agent(tmp_path, expression: str, top: str = "") -> Path:
    """An agent that raises with repr(expression) in its first act(): the report comes back on
    the error line, the one channel every level keeps open."""
    folder = tmp_path / "agent"
    folder.mkdir(exist_ok=True)
    path = folder / "agent.py"
    path.write_text(
        textwrap.dedent(f"""
        import os
        {top}
        class A:
            def reset(self, n, seed):
                pass
            def act(self, obs):
                raise RuntimeError("REPORT " + repr({expression}))
        """)
    )
    return path


def _report(path: Path, level: str, **limits) -> str:
    with Sandbox(inspect_submission(path), Limits(isolation=level, **limits)) as sandbox:
        agent = sandbox.agent("cramped_room")
        agent.reset(2, 0)
        with pytest.raises(SubmissionError) as err:
            agent.act(_obs())
    return str(err.value).split("REPORT ", 1)[1]


@pytest.mark.parametrize("level", LEVELS)
def test_submission_runs_in_a_fresh_working_directory_not_the_users(tmp_path, monkeypatch, level):
    monkeypatch.chdir(tmp_path)
    path = _reporting_agent(tmp_path, "(os.getcwd(), sorted(os.listdir('.')))")
    cwd, listing = ast.literal_eval(_report(path, level).rsplit(" (agent.py", 1)[0])
    assert (cwd != str(tmp_path), "agent" in listing) == (True, False)


@needs_bwrap
def test_bwrap_submission_reads_files_it_declares_in_an_allowed_folder(tmp_path):
    weights = tmp_path / "shared" / "weights.txt"
    weights.parent.mkdir()
    weights.write_text("declared-content")
    path = _reporting_agent(
        tmp_path,
        "open(os.path.join(os.path.dirname(__file__), '../shared/weights.txt')).read()",
        top='AHTBENCH_FILES = ["../shared/weights.txt"]',
    )
    report = _report(path, "bwrap", allowed_paths=(str(tmp_path / "shared"),))
    assert "declared-content" in report


@pytest.mark.parametrize("level", LEVELS + ["none"])
def test_submission_reads_its_weights_from_a_sub_folder(tmp_path, level):
    path = _reporting_agent(
        tmp_path,
        "open(os.path.join(os.path.dirname(__file__), 'weights/w.txt')).read()",
        top='AHTBENCH_FILES = ["weights/w.txt"]',
    )
    (path.parent / "weights").mkdir()
    (path.parent / "weights" / "w.txt").write_text("sub-folder-content")
    assert "sub-folder-content" in _report(path, level)


@pytest.mark.parametrize("level", LEVELS + ["none"])
def test_declared_file_outside_the_folder_is_refused_before_the_sandbox_starts(tmp_path, level):
    (tmp_path / "shared.txt").write_text("x")
    path = _reporting_agent(tmp_path, "1", top='AHTBENCH_FILES = ["../shared.txt"]')
    with pytest.raises(SubmissionError, match="declare only files inside .* names .*shared.txt$"):
        Sandbox(inspect_submission(path), Limits(isolation=level))


def test_allowed_folder_is_resolved_before_it_is_compared(tmp_path):
    from ahtbench.sandbox.declared import check_declared_files

    (tmp_path / "real").mkdir()
    (tmp_path / "real" / "w.pt").write_bytes(b"x")
    (tmp_path / "alias").symlink_to(tmp_path / "real")
    path = _reporting_agent(tmp_path, "1", top='AHTBENCH_FILES = ["../real/w.pt"]')
    check_declared_files(inspect_submission(path), [str(tmp_path / "alias")])  # no error


def test_a_folder_beside_the_allowed_one_with_its_name_as_prefix_is_not_inside_it(tmp_path):
    from ahtbench.sandbox.declared import check_declared_files

    (tmp_path / "data-evil").mkdir()
    (tmp_path / "data-evil" / "w.pt").write_bytes(b"x")
    path = _reporting_agent(tmp_path, "1", top='AHTBENCH_FILES = ["../data-evil/w.pt"]')
    with pytest.raises(SubmissionError, match="--allow-path DIR"):
        check_declared_files(inspect_submission(path), [str(tmp_path / "data")])


@needs_bwrap
def test_bwrap_submission_cannot_read_a_sibling_file_it_did_not_declare(tmp_path):
    (tmp_path / "other.txt").write_text("undeclared-content")
    path = _reporting_agent(
        tmp_path, "os.path.exists(os.path.join(os.path.dirname(__file__), '../other.txt'))"
    )
    assert _report(path, "bwrap").startswith("False")


@needs_bwrap
def test_bwrap_submission_has_no_network_interfaces_but_loopback(tmp_path):
    path = _reporting_agent(
        tmp_path, "sorted(n for _, n in socket.if_nameindex())", "import socket"
    )
    assert _report(path, "bwrap").startswith("['lo']")


def test_declared_files_must_be_a_literal_list_of_strings(tmp_path):
    path = tmp_path / "agent.py"
    path.write_text("import os\nAHTBENCH_FILES = [os.path.join('a', 'b')]\n")
    with pytest.raises(SubmissionError, match="AHTBENCH_FILES must be a literal list"):
        inspect_submission(path)


def test_declared_file_that_does_not_exist_is_named(tmp_path):
    path = tmp_path / "agent.py"
    path.write_text("AHTBENCH_FILES = ['missing.pt']\n")
    with pytest.raises(SubmissionError, match="names missing.pt, which does not exist"):
        inspect_submission(path)


def test_declared_files_are_resolved_against_the_agent_files_folder(tmp_path):
    (tmp_path / "w.pt").write_bytes(b"x")
    path = tmp_path / "sub" / "agent.py"
    path.parent.mkdir()
    path.write_text("AHTBENCH_FILES = ('../w.pt',)\n")
    assert inspect_submission(path).files == (tmp_path / "w.pt",)


# -- the Agent base class ------------------------------------------------------------------------


def test_agent_is_importable_from_the_package_top():
    from ahtbench import Agent
    from ahtbench.agent import Agent as ProtocolAgent

    assert Agent is ProtocolAgent


SUBCLASS_AGENT = """
import numpy as np
from ahtbench import Agent


class MyAgent(Agent):
    def reset(self, n_games, seed):
        self.rng = np.random.default_rng(seed)

    def act(self, obs):
        return self.rng.integers(0, 6, size=len(obs))
"""


@pytest.mark.parametrize("level", LEVELS + ["none"])
def test_subclass_only_submission_plays(tmp_path, level):
    path = tmp_path / "my_agent.py"
    path.write_text(SUBCLASS_AGENT)
    with Sandbox(inspect_submission(path), Limits(isolation=level)) as sandbox:
        agent = sandbox.agent("cramped_room")
        agent.reset(2, 3)
        actions = agent.act(_obs())
    assert (actions.shape, actions.dtype, bool(np.all((actions >= 0) & (actions < 6)))) == (
        (2,),
        np.int64,
        True,
    )


def test_subclass_with_a_layout_constructor_gets_the_layout(tmp_path):
    path = tmp_path / "my_agent.py"
    path.write_text(
        SUBCLASS_AGENT.replace(
            "class MyAgent(Agent):\n",
            "class MyAgent(Agent):\n    def __init__(self, layout):\n"
            "        assert layout == 'cramped_room'\n\n",
        )
    )
    with Sandbox(inspect_submission(path), Limits(isolation="process")) as sandbox:
        sandbox.load("cramped_room")


def test_none_level_runs_in_this_process(tmp_path):
    path = _reporting_agent(tmp_path, "os.getpid()")
    assert _report(path, "none").startswith(str(os.getpid()))


# -- lifetime ------------------------------------------------------------------------------------

HANGING_WITH_DAEMON = """
import os, time
def make_agent(layout):
    if os.fork() == 0:
        os.setsid()
        time.sleep(120)
        os._exit(0)
    time.sleep(120)
"""


@needs_bwrap
def test_nothing_of_the_submission_outlives_a_killed_evaluator_under_bwrap(tmp_path):
    # At the process level a daemon outlives an evaluator killed with SIGKILL: nothing is left
    # to kill it (docs/threat-model.md says so); bwrap's PID namespace dies with bwrap.
    level = "bwrap"
    import signal
    import subprocess
    import sys
    import time

    folder = tmp_path / f"outlive-{level}"
    folder.mkdir()
    (folder / "agent.py").write_text(HANGING_WITH_DAEMON)
    script = (
        "from ahtbench.sandbox import Limits, Sandbox;"
        "from ahtbench.submission import inspect_submission;"
        f"Sandbox(inspect_submission({str(folder / 'agent.py')!r}), "
        f"Limits(isolation={level!r})).load('cramped_room')"
    )
    evaluator = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    expected = 4  # bwrap, its init, the submission, its daemon
    deadline = time.monotonic() + 60
    while len(set(suite.processes_mentioning(str(folder))) - {evaluator.pid}) < expected:
        assert time.monotonic() < deadline and evaluator.poll() is None
        time.sleep(0.05)
    evaluator.send_signal(signal.SIGKILL)
    evaluator.wait()
    deadline = time.monotonic() + 10
    while (alive := suite.processes_mentioning(str(folder))) and time.monotonic() < deadline:
        time.sleep(0.05)
    for pid in alive:  # do not leave them behind for the rest of the run
        os.kill(pid, signal.SIGKILL)
    assert alive == []


# -- speed (pytest-benchmark; measured with --benchmark-enable, see docs/threat-model.md) -------


@pytest.mark.parametrize("level", LEVELS)
def test_bench_sandbox_start_and_load(benchmark, level):
    """Starting a submission process and loading the bundled random agent, then closing it."""
    benchmark.group = "sandbox start + load + close"
    submission = inspect_submission(REPO / "agents" / "examples" / "random_agent.py")

    def start_and_load():
        with Sandbox(submission, Limits(isolation=level)) as sandbox:
            sandbox.load("cramped_room")

    benchmark.pedantic(start_and_load, rounds=10, warmup_rounds=1)


@pytest.mark.parametrize("level", LEVELS)
def test_bench_sandbox_act_on_200_games(benchmark, level):
    """One act() round trip of the bundled random agent on 200 cramped_room games."""
    benchmark.group = "sandbox act, 200 games"
    submission = inspect_submission(REPO / "agents" / "examples" / "random_agent.py")
    obs = _obs(200)
    with Sandbox(submission, Limits(isolation=level)) as sandbox:
        agent = sandbox.agent("cramped_room")
        agent.reset(200, 0)
        actions = benchmark(agent.act, obs)
    assert actions.shape == (200,)


# -- limits a submission cannot choose (the hostile cases are `suite.LIMIT_CASES`) ---------------


def _outside_declaring_agent(tmp_path) -> Path:
    (tmp_path / "outside.txt").write_text("not the submission's")
    return _reporting_agent(tmp_path, "1", top='AHTBENCH_FILES = ["../outside.txt"]')


def test_play_refuses_a_declared_file_outside_the_folder_in_one_line(tmp_path, capsys):
    agent = _outside_declaring_agent(tmp_path)
    assert cli.main(["play", "--agents", f"{agent},idle"]) == 2
    err = capsys.readouterr().err
    assert (len(err.strip().splitlines()), "--allow-path DIR" in err) == (1, True), err


def test_play_takes_allow_path_as_evaluate_does(tmp_path, capsys):
    agent = tmp_path / "agent" / "agent.py"
    agent.parent.mkdir()
    source = (REPO / "agents" / "examples" / "random_agent.py").read_text()
    agent.write_text('AHTBENCH_FILES = ["../outside.txt"]\n' + source)
    (tmp_path / "outside.txt").write_text("allowed")
    argv = ["play", "--agents", f"{agent},idle", "--allow-path", str(tmp_path)]
    assert cli.main(argv) == 0, capsys.readouterr().err


def test_serve_refuses_a_declared_file_outside_the_folder_in_one_line(tmp_path, capsys):
    agent = _outside_declaring_agent(tmp_path)
    assert cli.main(["serve", "--agents", str(agent)]) == 2
    err = capsys.readouterr().err
    assert (len(err.strip().splitlines()), "--allow-path DIR" in err) == (1, True), err


def test_evaluate_takes_allow_path_for_declared_files_outside_the_folder(tmp_path):
    agent = tmp_path / "agent" / "agent.py"
    agent.parent.mkdir()
    source = (REPO / "agents" / "examples" / "random_agent.py").read_text()
    agent.write_text('AHTBENCH_FILES = ["../shared"]\n' + source)
    (tmp_path / "shared").mkdir()
    db = ["--db", str(tmp_path / "r.sqlite")]
    refused = _evaluate([str(agent), *db, *EVAL_ARGS])
    allowed = _evaluate([str(agent), *db, *EVAL_ARGS, "--allow-path", str(tmp_path / "shared")])
    assert (refused[0], allowed[0]) == (2, 0), (refused[2], allowed[2])


TIME_FLAGS = ["--load-timeout", "--call-timeout", "--time-budget"]
SIZE_LIMITS = [("--proc-limit", "0"), ("--disk-limit", "0"), ("--memory-limit", "0")]
TIME_LIMITS = [(flag, value) for flag in TIME_FLAGS for value in ("0", "-1", "nan")]


@pytest.mark.parametrize(("flag", "value"), [*SIZE_LIMITS, *TIME_LIMITS])
def test_a_limit_that_lets_nothing_run_is_a_one_line_error(tmp_path, flag, value):
    agent = str(REPO / "agents" / "examples" / "random_agent.py")
    code, _, err = _evaluate([agent, "--db", str(tmp_path / "r.sqlite"), *EVAL_ARGS, flag, value])
    assert (code, len(err.strip().splitlines()), flag in err) == (2, 1, True), err


@pytest.mark.parametrize("command", ["evaluate", "play"])
def test_a_memory_limit_too_small_for_the_submissions_imports_names_the_limit(
    tmp_path, capsys, command
):
    agent = str(REPO / "agents" / "examples" / "random_agent.py")
    if command == "evaluate":
        argv = [agent, "--db", str(tmp_path / "r.sqlite"), *EVAL_ARGS]
    else:
        argv = ["--agents", f"{agent},random"]
    # numpy's extension modules no longer fit: the loader's mmap is refused
    assert cli.main([command, *argv, "--memory-limit", "80"]) == 2
    err = capsys.readouterr().err
    assert (len(err.strip().splitlines()), "the --memory-limit" in err) == (1, True), err


def test_the_isolation_line_says_which_limits_the_level_cannot_hold(tmp_path, monkeypatch):
    from ahtbench.sandbox import caps

    monkeypatch.setattr(caps, "pids_cgroup_parent", lambda: None)
    agent = str(REPO / "agents" / "examples" / "random_agent.py")
    argv = [agent, "--db", str(tmp_path / "r.sqlite"), *EVAL_ARGS, "--isolation", "process"]
    code, out, _ = _evaluate([*argv, "--json", str(tmp_path / "s.json")])
    line = " ".join(out.split())
    summary = json.loads((tmp_path / "s.json").read_text())
    assert (code, "not enforced here: --disk-limit caps each file only" in line) == (0, True), out
    assert "--proc-limit" in line and len(summary["unenforced_limits"]) == 2


@needs_bwrap
def test_bwrap_with_a_sized_tmpfs_holds_every_limit_where_a_pids_cgroup_is_writable():
    from ahtbench.sandbox import caps

    if caps.pids_cgroup_parent() is None or not caps.bwrap_sizes_tmpfs():
        pytest.skip("no writable pids cgroup, or a bubblewrap without --size")
    submission = inspect_submission(REPO / "agents" / "examples" / "random_agent.py")
    with Sandbox(submission, Limits(isolation="bwrap")) as sandbox:
        assert (sandbox.process_cap, sandbox.unenforced) == ("cgroup", [])


@needs_bwrap
def test_bwrap_dev_is_read_only_and_its_shm_is_small(tmp_path):
    from ahtbench.sandbox import caps

    if not caps.bwrap_sizes_tmpfs():
        pytest.skip("a bubblewrap without --size")
    path = _reporting_agent(
        tmp_path,
        "(os.access('/dev', os.W_OK), os.statvfs('/dev/shm').f_blocks"
        " * os.statvfs('/dev/shm').f_frsize >> 20)",
    )
    writable, shm_mb = ast.literal_eval(_report(path, "bwrap").rsplit(" (agent.py", 1)[0])
    assert (writable, shm_mb) == (False, caps.SHM_MB)


TORCH_TWO_THREADS = """
import numpy as np
import torch

torch.set_num_threads(2)


class TwoThreads:
    def reset(self, n_games, seed):
        self.w = torch.randn(512, 512)

    def act(self, obs):
        scores = torch.from_numpy(obs.reshape(len(obs), -1)[:, :512].astype(np.float32)) @ self.w
        assert torch.get_num_threads() == 2
        return (scores[:, :6].argmax(1).numpy() % 6).astype(np.int64)
"""


@pytest.mark.parametrize("level", LEVELS)
def test_torch_with_two_threads_plays_within_the_default_limits(tmp_path, level):
    path = tmp_path / "agent" / "torch_agent.py"
    path.parent.mkdir()
    path.write_text(TORCH_TWO_THREADS)
    with Sandbox(inspect_submission(path), Limits(isolation=level)) as sandbox:
        agent = sandbox.agent("cramped_room")
        agent.reset(4, 0)
        actions = [agent.act(_obs(4)) for _ in range(3)]
    assert [a.shape for a in actions] == [(4,)] * 3


@pytest.mark.parametrize("example", ["random_agent.py", "torch_policy_agent.py"])
@pytest.mark.parametrize("level", LEVELS)
def test_bundled_examples_play_within_the_default_limits(example, level):
    submission = inspect_submission(REPO / "agents" / "examples" / example)
    with Sandbox(submission, Limits(isolation=level)) as sandbox:
        agent = sandbox.agent("cramped_room")
        agent.reset(2, 0)
        assert agent.act(_obs()).shape == (2,)


FORK_LOOP = """
import os, time


class ForkLoop:
    def reset(self, n_games, seed):
        pass

    def act(self, obs):
        for _ in range(300):  # bounded for a machine where the cap fails; it stops far sooner
            if os.fork() == 0:
                time.sleep(30)
                os._exit(0)
        raise RuntimeError("300 forks; none was refused")
"""

_NOBODY_PROBE = """
import sys
from ahtbench.sandbox import Limits, Sandbox
from ahtbench.submission import inspect_submission

Sandbox(inspect_submission(sys.argv[1]), Limits(isolation="bwrap")).load("cramped_room")
"""

_AS_NOBODY = """
import sys
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.sandbox import Limits, Sandbox
from ahtbench.submission import SubmissionError, inspect_submission

sandbox = Sandbox(inspect_submission(sys.argv[1]), Limits(isolation="bwrap", call_s=20))
agent = sandbox.agent("cramped_room")
agent.reset(2, 0)
try:
    agent.act(observe(engine.reset(get_layout("cramped_room"), 2, 0))[0])
except SubmissionError as err:
    print(sandbox.process_cap, "|", err)
"""


SETPRIV_NOBODY = ["/usr/bin/setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]


@needs_bwrap
@pytest.mark.skipif(
    os.geteuid() != 0 or not Path(SETPRIV_NOBODY[0]).exists(),
    reason="runs an evaluator as the user nobody: needs root and setpriv",
)
def test_an_ordinary_users_bwrap_caps_processes_with_rlimit_nproc_in_its_user_namespace():
    # Root is exempt from RLIMIT_NPROC (and has the cgroup): an ordinary user's evaluator, which
    # cannot make cgroups, gets the cap from the sandbox's user namespace instead.
    import shutil
    import subprocess
    import sys
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="ahtbench-nobody-"))  # pytest's folders are root's
    try:
        folder.chmod(0o755)
        (folder / "cache").mkdir(mode=0o777)
        (folder / "agent.py").write_text(FORK_LOOP)
        env = {**os.environ, "HOME": str(folder), "AHTBENCH_CACHE": str(folder / "cache")}
        probe = [sys.executable, "-c", _NOBODY_PROBE, str(REPO / "agents/examples/random_agent.py")]
        probed = subprocess.run(SETPRIV_NOBODY + probe, capture_output=True, env=env, cwd=REPO)
        if probed.returncode != 0:  # e.g. Python lives in a folder that is root's alone
            pytest.skip("the user nobody cannot start a bwrap sandbox here")
        script = [sys.executable, "-c", _AS_NOBODY, str(folder / "agent.py")]
        done = subprocess.run(
            SETPRIV_NOBODY + script, capture_output=True, text=True, timeout=180, env=env, cwd=REPO
        )
        survivors = suite.processes_mentioning(str(folder))
        for pid in survivors:
            os.kill(pid, 9)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    assert done.stdout.startswith("rlimit |"), done.stdout + done.stderr
    assert ("--proc-limit of 64" in done.stdout, survivors) == (True, []), done.stdout


def test_a_ray_worker_plays_the_declared_files_from_its_copy_under_the_same_rule(tmp_path):
    # The driver checked the declared files against --allow-path (its own folders); a worker
    # maps them into its copy of the shipped files, and the copy is their one allowed folder.
    from ahtbench.backends.files import FileBundle
    from ahtbench.evaluate.pairs import Pair
    from ahtbench.evaluate.workers import Task, _played_from
    from ahtbench.sandbox.declared import check_declared_files

    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "w.txt").write_text("weights")
    agent = _reporting_agent(tmp_path, "1", top='AHTBENCH_FILES = ["../data/w.txt"]')
    submission = inspect_submission(agent)
    limits = Limits(allowed_paths=(str(tmp_path / "data"),))
    check_declared_files(submission, limits.allowed_paths)  # the driver's check passes
    bundle = FileBundle.of([agent, tmp_path / "data" / "w.txt"])
    copy = bundle.materialize(tmp_path / "worker")
    task = Task((Pair("p", "c", "cramped_room", 1, 0),), submission, "m", limits)
    local = _played_from(task, bundle, copy)
    assert local.agent.files == (copy / "data" / "w.txt",)
    assert local.limits.allowed_paths == (str(copy),)
    check_declared_files(local.agent, local.limits.allowed_paths)  # and the worker's


def test_cgroups_left_by_a_killed_evaluator_are_removed_and_live_ones_kept(tmp_path):
    from ahtbench.sandbox import caps

    dead = int(Path("/proc/sys/kernel/pid_max").read_text()) + 1  # no process has this PID
    for name in (f"{dead}-0", f"{os.getpid()}-0", f"probe-{dead}", "other"):
        (tmp_path / f"{caps.CGROUP_PREFIX}{name}").mkdir()
    caps._remove_orphans(tmp_path)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == [f"{caps.CGROUP_PREFIX}{os.getpid()}-0", f"{caps.CGROUP_PREFIX}other"]
