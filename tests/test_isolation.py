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


@needs_bwrap
@pytest.mark.parametrize("check", CHECKS)
@pytest.mark.parametrize("case", suite.ATTACKS)
def test_bwrap_contains_hostile_submission(hostile, case, check):
    outcome = hostile[(case, "bwrap")]
    assert outcome.checks[check], (outcome.stderr, outcome.changed, outcome.survivors)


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


def _report(path: Path, level: str) -> str:
    with Sandbox(inspect_submission(path), Limits(isolation=level)) as sandbox:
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
def test_bwrap_submission_reads_files_it_declares(tmp_path):
    weights = tmp_path / "shared" / "weights.txt"
    weights.parent.mkdir()
    weights.write_text("declared-content")
    path = _reporting_agent(
        tmp_path,
        "open(os.path.join(os.path.dirname(__file__), '../shared/weights.txt')).read()",
        top='AHTBENCH_FILES = ["../shared/weights.txt"]',
    )
    assert "declared-content" in _report(path, "bwrap")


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
