"""The sandbox: a submission runs in its own process, and whatever it does wrong ends its evaluation
with one line while the results store stays as it was."""

import contextlib
import io
import json
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from ahtbench import cli, nets
from ahtbench.hashing import sha256_file
from ahtbench.nets import ActorCritic, PolicyConfig
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.sandbox import Limits, Sandbox, isolation
from ahtbench.store import Store
from ahtbench.submission import SubmissionError, inspect_submission, load_factory

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "agents" / "examples"
FAKE = "tests.fixtures.fake_partners"
# Tests whose submission reports back through a file need a level that lets it write one;
# tests/test_isolation.py holds what bwrap keeps a submission from.
WRITES_FILES = Limits(isolation="process")
BASE_ARGS = ["--registry", FAKE, "--layouts", "cramped_room", "--partners", "idle*"]
BASE_ARGS += ["--episodes", "2"]  # 4 games per act call
# The strongest level here, named: where auto falls back it adds a warning line to stderr.
BASE_ARGS += ["--isolation", "bwrap" if isolation.bwrap_problem() is None else "process"]

OK_AGENT = """
import numpy as np
class A:
    def reset(self, n, seed):
        pass
    def act(self, obs):
        return np.full(len(obs), 4)
"""


def _agent(body: str, reset: str = "pass", top: str = "") -> str:
    """An agent file whose act() runs `body` (obs and n = len(obs) in scope)."""
    return textwrap.dedent(f"""
        import os, sys, time
        import numpy as np
        {top}
        class A:
            def reset(self, n_games, seed):
                {reset}
            def act(self, obs):
                n = len(obs)
                {body}
        """)


def _checkpoint(tmp, corrupt=None):
    path = tmp / "policy.pt"
    model = ActorCritic(PolicyConfig.for_layout("cramped_room"))
    nets.save_policy(path, model, layout="cramped_room", seed=0, steps=0, trainer="init")
    if corrupt:
        corrupt(path)
    return path


def _no_manifest(path):
    path.with_suffix(".json").unlink()


def _bad_json(path):
    path.with_suffix(".json").write_text("{not json")


def _changed_weights(path):
    path.write_bytes(path.read_bytes()[:-10] + b"0123456789")


def _wrong_weights(path):
    import torch

    torch.save({"state_dict": {"w": torch.zeros(3)}}, path)
    manifest = json.loads(path.with_suffix(".json").read_text())
    manifest["sha256"] = sha256_file(path)
    path.with_suffix(".json").write_text(json.dumps(manifest))


# id -> (what to write: source text, or a function of the folder returning a path;
#        extra command-line options; a regex the error line must match)
CASES = {
    "syntax-error": ("def make_agent(layout)\n    return 1\n", [], r"syntax error at line 1"),
    "null-bytes": ("x = 1\0\n", [], r"is not Python source"),
    "empty-file": ("", [], r"defines no make_agent\(layout\) and no Agent class"),
    "no-factory": ("import numpy\nVALUE = 3\n", [], r"defines no make_agent"),
    "make-agent-not-callable": ("make_agent = 3\n", [], r"make_agent is a int, not a function"),
    "two-agent-classes": (
        OK_AGENT + "class B(A):\n    pass\n",
        [],
        r"defines 2 Agent classes \(A, B\)",
    ),
    "constructor-needs-arguments": (
        OK_AGENT.replace("class A:", "class A:\n    def __init__(self, a, b): ..."),
        [],
        r"A\(\) needs arguments \['a', 'b'\]",
    ),
    "make-agent-returns-int": (
        "def make_agent(layout):\n    return 42\n",
        [],
        r"has no reset or act",
    ),
    "raises-at-import": (
        "raise RuntimeError('boom at import')\n",
        [],
        r"import raised RuntimeError: boom at import \(agent\.py:1\)",
    ),
    "raises-in-make-agent": (
        "def make_agent(layout):\n    raise ValueError('no ' + layout)\n",
        [],
        r"make_agent\('cramped_room'\) raised ValueError: no cramped_room \(agent\.py:2\)",
    ),
    "raises-in-reset": (
        _agent("return np.zeros(n, int)", reset="{}['k']"),
        [],
        r"reset\(\) raised KeyError",
    ),
    "raises-in-act": (
        _agent("return 1 / 0"),
        [],
        r"act\(\) raised ZeroDivisionError: division by zero",
    ),
    "hangs-at-import": (
        "import time\nwhile True:\n    time.sleep(0.05)\n",
        ["--load-timeout", "1"],
        r"import \+ make_agent\('cramped_room'\) did not return within 1 s",
    ),
    "hangs-in-reset": (
        _agent("return np.zeros(n, int)", reset="time.sleep(3600)"),
        ["--call-timeout", "1"],
        r"reset\(\) did not return within 1 s",
    ),
    "hangs-in-act": (
        _agent("while True: pass"),
        ["--call-timeout", "1"],
        r"act\(\) did not return within 1 s",
    ),
    "exceeds-time-budget": (
        _agent("time.sleep(0.02); return np.zeros(n, int)"),
        ["--time-budget", "1.5"],
        r"used up its total time budget of 1.5 s",
    ),
    "wrong-shape": (_agent("return np.zeros(n - 1, int)"), [], r"shape \(3,\); expected \(4,\)"),
    "two-dimensional": (_agent("return np.zeros((n, 1), int)"), [], r"shape \(4, 1\)"),
    "float-fractions": (_agent("return np.full(n, 1.5)"), [], r"non-integer actions"),
    "nan": (_agent("return np.full(n, np.nan)"), [], r"NaN or infinite actions"),
    "out-of-range": (_agent("return np.full(n, 6)"), [], r"action outside \[0, 6\): 6"),
    "negative": (_agent("return np.full(n, -1)"), [], r"action outside \[0, 6\): -1"),
    "strings": (_agent("return ['up'] * n"), [], r"dtype <U2; expected integers"),
    "none": (_agent("return None"), [], r"shape \(\); expected \(4,\)"),
    "mixed-objects": (_agent("return [1, None, 2, 3]"), [], r"dtype object; expected integers"),
    "huge-stdout": (
        _agent("print('x' * 5_000_000); return np.zeros(n, int)"),
        [],
        r"printed more than 1048576 bytes during act\(\)",
    ),
    "os-exit-in-act": (
        _agent("os._exit(3)"),
        [],
        r"submission process exited with code 3 during act\(\)",
    ),
    "sys-exit-in-act": (_agent("sys.exit(4)"), [], r"act\(\) called sys.exit\(4\)"),
    "killed-in-act": (
        _agent("os.kill(os.getpid(), 9)"),
        [],
        r"submission process was killed by SIGKILL during act\(\)",
    ),
    "memory-bomb": (
        _agent("hoard = [bytearray(1 << 26) for _ in range(1000)]"),
        ["--memory-limit", "1024"],
        r"act\(\) raised MemoryError: out of memory \(the sandbox allows 1024 MiB of address "
        r"space: the --memory-limit\)",
    ),
    "nonexistent-file": (lambda tmp: tmp / "missing.py", [], r"missing\.py does not exist"),
    "directory": (lambda tmp: tmp, [], r"is a directory; pass the agent \.py file"),
    "wrong-extension": (
        lambda tmp: (tmp / "agent.txt", (tmp / "agent.txt").write_text("x"))[0],
        [],
        r"has extension '\.txt'; expected an agent \.py file, a checkpoint \.pt or an ONNX model",
    ),
    "checkpoint-manifest-passed": (
        lambda tmp: _checkpoint(tmp).with_suffix(".json"),
        [],
        r"policy\.json is a checkpoint manifest; pass the checkpoint policy\.pt itself",
    ),
    "checkpoint-without-manifest": (
        lambda tmp: _checkpoint(tmp, _no_manifest),
        [],
        r"has no manifest policy\.json beside it",
    ),
    "checkpoint-bad-manifest": (
        lambda tmp: _checkpoint(tmp, _bad_json),
        [],
        r"manifest policy\.json is malformed",
    ),
    "checkpoint-sha-mismatch": (
        lambda tmp: _checkpoint(tmp, _changed_weights),
        [],
        r"does not match the manifest's",
    ),
    "checkpoint-wrong-weights": (
        lambda tmp: _checkpoint(tmp, _wrong_weights),
        [],
        r"weights do not load into the manifest's network",
    ),
    "checkpoint-other-layout": (
        lambda tmp: _checkpoint(tmp),
        ["--layouts", "coordination_ring"],
        r"checkpoint policy\.pt plays only cramped_room; drop the other --layouts",
    ),
}


def _evaluate_cli(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["evaluate", *argv])
    return code, err.getvalue()


def _snapshot(db_path):
    with Store(db_path) as s:
        return s.episodes(), s.runs()[["id", "status", "partner_id", "seat", "wall_s"]]


@pytest.fixture(scope="module")
def malformed(tmp_path_factory):
    """Evaluate every case into one store that already holds a good submission's results."""
    base = tmp_path_factory.mktemp("malformed")
    db = base / "results.sqlite"
    code, _ = _evaluate_cli([str(EXAMPLES / "random_agent.py"), "--db", str(db), *BASE_ARGS])
    assert code == 0
    before_episodes, before_runs = _snapshot(db)
    outcomes = {}
    for case, (what, extra, _) in CASES.items():
        folder = base / case
        folder.mkdir()
        if callable(what):
            path = what(folder)
        else:
            path = folder / "agent.py"
            path.write_text(what)
        code, err = _evaluate_cli([str(path), "--db", str(db), *BASE_ARGS, *extra])
        with Store(db) as s:
            integrity = s.integrity()
        episodes, runs = _snapshot(db)
        kept = runs.merge(before_runs, how="inner").shape[0] == len(before_runs)
        same = episodes.merge(before_episodes, how="inner").shape[0] == len(before_episodes)
        outcomes[case] = {
            "code": code,
            "stderr": err,
            "integrity": integrity,
            "earlier_intact": kept and same,
        }
    return outcomes


@pytest.mark.parametrize("case", CASES)
def test_malformed_submission_error_names_the_problem(malformed, case):
    assert re.search(CASES[case][2], malformed[case]["stderr"]), malformed[case]["stderr"]


@pytest.mark.parametrize("case", CASES)
def test_malformed_submission_fails_with_exit_2_and_one_line(malformed, case):
    out = malformed[case]
    assert (out["code"], len(out["stderr"].strip().splitlines())) == (2, 1), out["stderr"]


@pytest.mark.parametrize("case", CASES)
def test_malformed_submission_leaves_the_store_consistent(malformed, case):
    assert malformed[case]["integrity"] == "ok"


@pytest.mark.parametrize("case", CASES)
def test_malformed_submission_leaves_earlier_results_intact(malformed, case):
    assert malformed[case]["earlier_intact"]


def test_there_are_at_least_twenty_malformed_cases():
    assert len(CASES) >= 20


# -- the channel ---------------------------------------------------------------------------------


def _obs(n=4, layout="cramped_room", seed=0):
    return observe(engine.reset(get_layout(layout), n, seed))[0]


def _write(tmp_path, source, name="agent.py"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(source))
    return inspect_submission(path)


def test_sandboxed_agent_acts_exactly_like_the_same_agent_in_process():
    sub = inspect_submission(EXAMPLES / "random_agent.py")
    local = load_factory(sub)("cramped_room")
    local.reset(4, 9)
    with Sandbox(sub) as sandbox:
        remote = sandbox.agent("cramped_room")
        remote.reset(4, 9)
        assert all(np.array_equal(remote.act(_obs()), local.act(_obs())) for _ in range(20))


def test_submission_receives_only_layout_game_count_seed_and_observations(tmp_path):
    log = tmp_path / "calls.json"
    sub = _write(
        tmp_path,
        f"""
        import json, numpy as np
        LOG = []
        def make_agent(*args, **kwargs):
            LOG.append(["make_agent", [repr(a) for a in args], sorted(kwargs)])
            return Agent()
        class Agent:
            def reset(self, *args, **kwargs):
                LOG.append(["reset", [type(a).__name__ for a in args], sorted(kwargs)])
            def act(self, *args, **kwargs):
                LOG.append(["act", [(str(a.dtype), a.shape) for a in args], sorted(kwargs)])
                json.dump(LOG, open({str(log)!r}, "w"))
                return np.zeros(len(args[0]), int)
        """,
    )
    with Sandbox(sub, WRITES_FILES) as sandbox:
        agent = sandbox.agent("cramped_room")
        agent.reset(4, 1)
        agent.act(_obs())
    assert json.loads(log.read_text()) == [
        ["make_agent", ["'cramped_room'"], []],
        ["reset", ["int", "int"], []],
        ["act", [["uint8", [4, 4, 5, 26]]], []],
    ]


def test_reset_seeds_the_global_rngs(tmp_path):
    sub = _write(
        tmp_path,
        """
        import numpy as np
        class A:
            def reset(self, n, seed): ...
            def act(self, obs):
                return np.random.randint(0, 6, size=len(obs))
        """,
    )
    with Sandbox(sub) as sandbox:
        agent = sandbox.agent("cramped_room")
        runs = []
        for _ in range(2):
            agent.reset(4, 123)
            runs.append([agent.act(_obs()) for _ in range(5)])
    assert np.array_equal(runs[0], runs[1])


def test_submission_output_is_captured_not_shown(tmp_path, capfd):
    sub = _write(tmp_path, OK_AGENT.replace("return np.full", "print('LOUD'); return np.full"))
    with Sandbox(sub) as sandbox:
        agent = sandbox.agent("cramped_room")
        agent.reset(4, 0)
        agent.act(_obs())
    assert "LOUD" not in capfd.readouterr().out


def test_files_loaded_by_an_agent_file_are_recorded():
    with Sandbox(inspect_submission(EXAMPLES / "torch_policy_agent.py")) as sandbox:
        sandbox.load("cramped_room")
        assert str(EXAMPLES / "checkpoints" / "cramped_room.pt") in sandbox.inputs


def test_files_loaded_ahead_by_prefetch_are_recorded_as_by_load():
    with Sandbox(inspect_submission(EXAMPLES / "torch_policy_agent.py")) as sandbox:
        sandbox.prefetch("cramped_room", "counter_circuit")
        sandbox.load("counter_circuit")
        assert {
            str(EXAMPLES / "checkpoints" / f"{lay}.pt")
            for lay in ("cramped_room", "counter_circuit")
        } <= sandbox.inputs


def test_a_prefetched_agent_acts_exactly_like_a_loaded_one():
    sub = inspect_submission(EXAMPLES / "random_agent.py")
    with Sandbox(sub) as loaded, Sandbox(sub) as ahead:
        loaded.load("cramped_room")
        ahead.prefetch("cramped_room")
        one, two = loaded.agent("cramped_room"), ahead.agent("cramped_room")
        one.reset(4, 9)
        two.reset(4, 9)
        assert all(np.array_equal(one.act(_obs()), two.act(_obs())) for _ in range(5))


def test_a_prefetched_load_that_raises_fails_at_load_with_one_line(tmp_path):
    sub = _write(tmp_path, "raise RuntimeError('no weights here')\n")
    with Sandbox(sub) as sandbox:
        sandbox.prefetch("cramped_room")  # sends the request only
        with pytest.raises(SubmissionError, match="no weights here"):
            sandbox.load("cramped_room")


def _alive(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has finished running


def _wait_gone(pid, seconds=10.0):
    deadline = time.monotonic() + seconds
    while _alive(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_closing_the_sandbox_kills_processes_the_submission_started(tmp_path):
    pid_file = tmp_path / "pid"
    sub = _write(
        tmp_path,
        f"""
        import subprocess
        def make_agent(layout):
            p = subprocess.Popen(["sleep", "600"])
            open({str(pid_file)!r}, "w").write(str(p.pid))
            return object()
        """,
    )
    with pytest.raises(SubmissionError, match="has no reset or act"):
        Sandbox(sub, WRITES_FILES).load("cramped_room")
    assert _wait_gone(int(pid_file.read_text()))


def test_submission_process_dies_with_a_killed_evaluator(tmp_path):
    pid_file = tmp_path / "pid"
    _write(
        tmp_path,
        f"""
        import os
        def make_agent(layout):
            open({str(pid_file)!r}, "w").write(str(os.getpid()))
            import time
            while True:
                time.sleep(1)
        """,
    )
    script = (
        "from ahtbench.sandbox import Limits, Sandbox;"
        "from ahtbench.submission import inspect_submission;"
        f"Sandbox(inspect_submission({str(tmp_path / 'agent.py')!r}), "
        "Limits(isolation='process')).load('cramped_room')"
    )
    evaluator = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    deadline = time.monotonic() + 60
    while not pid_file.exists() or not pid_file.read_text():
        assert time.monotonic() < deadline and evaluator.poll() is None
        time.sleep(0.05)
    evaluator.send_signal(signal.SIGKILL)
    evaluator.wait()
    assert _wait_gone(int(pid_file.read_text()))


def test_failure_inside_a_worker_process_ends_with_exit_2_and_one_line(tmp_path):
    path = tmp_path / "agent.py"
    path.write_text(_agent("return np.full(n, 9)"))
    db = tmp_path / "r.sqlite"
    code, err = _evaluate_cli([str(path), "--db", str(db), *BASE_ARGS, "--workers", "2"])
    assert (code, len(err.strip().splitlines()), "outside [0, 6): 9" in err) == (2, 1, True), err
