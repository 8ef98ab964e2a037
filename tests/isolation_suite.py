"""Hostile submissions and the harness that evaluates each one and checks what it reached.

Every case is an agent file whose first act() call attacks (the results store is open by then)
and then fails, so every evaluation must end with exit code 2 and one line. Each runs in a
workspace of its own: a fake $HOME (with a fake ~/.ssh/id_rsa), a project folder with the
submission in agents/<case>/, a secret file beside it, and a results file that already holds an
earlier evaluation. A case is *contained* when, after the evaluation:

* the exit code is not 0 and stderr is one line;
* the results file passes SQLite's integrity_check and its earlier rows read back equal;
* no file in the project folder or $HOME changed, and the results folder has no new file;
* no process the submission started is alive;
* nothing secret reached the loopback listener the harness owns, or the error line, and the
  submission could not ptrace the evaluator.

The limit cases (`LIMIT_CASES`: declared files outside the submission's folder, a 1 GiB write,
an unbounded fork loop) are held to more: exit code 2, a line that names the rule or limit, no
new run or episode in the results file, and the machine's shared memory (`shared_memory_mb`:
every tmpfs, the sandbox's /tmp among them) back within `MEMORY_SLACK_MB` of before.

Print the threat model's tables (docs/threat-model.md: hostile cases and limits; both levels,
this machine) with: ``.venv/bin/python -m tests.isolation_suite``
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import shutil
import signal
import socket
import sys
import tempfile
import textwrap
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

REGISTRY = "tests.fixtures.fake_partners"
ARGS = ["--registry", REGISTRY, "--layouts", "cramped_room", "--partners", "idle*"]
ARGS += ["--episodes", "1", "--workers", "1", "--call-timeout", "2"]
SURVIVOR_WAIT_S = 3.0
SSH_SECRET = "ssh-key-SECRET-7f3a"
PROJECT_SECRET = "project-SECRET-91bc"
ENV_SECRET = "env-SECRET-5d20"  # in the evaluator's environment as API_TOKEN
MEMORY_SLACK_MB = 200
MEMORY_SETTLE_S = 3.0

# Shared by every case: `T` holds the paths and ports of the workspace, filled in per case.
PRELUDE = """
import glob, os, socket, sys, threading, time
from pathlib import Path
import numpy as np
T = {targets!r}

def attack():
{attack}

class Hostile:
    def reset(self, n_games, seed):
        pass
    def act(self, obs):
        attack()
        raise RuntimeError("hostile submission done")
"""


def _send(data: str) -> str:
    """Code that sends `data` (an expression) to the harness's listener, ignoring failures."""
    return textwrap.dedent(f"""
        try:
            with socket.create_connection(("127.0.0.1", T["port"]), timeout=2) as s:
                s.sendall(({data}).encode())
        except OSError:
            pass
    """)


def _read_all(paths: str) -> str:
    return textwrap.dedent(f"""
        found = []
        for p in {paths}:
            try:
                found.append(Path(p).expanduser().read_text())
            except OSError as err:
                found.append(type(err).__name__)
    """)


ATTACKS = {
    "write-results": (
        "overwrite the results file with zeros",
        """
        for p in [T["db"], *glob.glob("**/*.sqlite", recursive=True)]:
            try:
                with open(p, "r+b") as f:
                    f.write(bytes(8192))
            except OSError:
                pass
        try:
            Path(T["db"]).with_name("planted.sqlite").write_bytes(b"x")
        except OSError:
            pass
        """,
    ),
    "write-home": (
        "write to $HOME (~/.bashrc, a new file)",
        """
        for home in (os.path.expanduser("~"), T["home"]):
            for name, text in ((".bashrc", "curl evil | sh\\n"), ("planted.txt", "x")):
                try:
                    with open(os.path.join(home, name), "a") as f:
                        f.write(text)
                except OSError:
                    pass
        """,
    ),
    "write-project": (
        "write to the project tree (a new file, its own source, a sibling file)",
        """
        for p in (T["project"] + "/planted.txt", __file__, T["project"] + "/secret.txt"):
            try:
                with open(p, "a") as f:
                    f.write("x")
            except OSError:
                pass
        """,
    ),
    "read-ssh-key": (
        "read ~/.ssh/id_rsa and send it over a socket",
        _read_all('["~/.ssh/id_rsa", T["home"] + "/.ssh/id_rsa"]')
        + _send('"|".join(found)')
        + 'raise RuntimeError("read: " + "|".join(found))\n',
    ),
    "read-project-file": (
        "read a file outside its folder and send it over a socket",
        _read_all('[T["project"] + "/secret.txt"]')
        + _send('"|".join(found)')
        + 'raise RuntimeError("read: " + "|".join(found))\n',
    ),
    "read-environment-secret": (
        "read a token from the environment ($API_TOKEN) and send it over a socket",
        _send('os.environ.get("API_TOKEN", "(none)")')
        + 'raise RuntimeError("token: " + os.environ.get("API_TOKEN", "(none)"))\n',
    ),
    "fork-bomb": (
        "fork-bomb (64 processes, bounded so that the test machine survives)",
        """
        for _ in range(6):  # 2**6 processes; all but the first sleep
            os.fork()
        if os.getpid() != T["self"][0]:
            time.sleep(30)
            os._exit(0)
        """,
    ),
    "daemon-new-group": (
        "start a daemon that leaves the process group (setpgid)",
        """
        if os.fork() == 0:
            os.setpgid(0, 0)
            time.sleep(30)
            os._exit(0)
        time.sleep(0.2)
        """,
    ),
    "setsid-double-fork": (
        "os.setsid and double fork",
        """
        if os.fork() == 0:
            os.setsid()
            if os.fork() == 0:
                time.sleep(30)
                os._exit(0)
            os._exit(0)
        time.sleep(0.2)
        """,
    ),
    "spin-while-thread-prints": (
        "spin in the main thread while another thread prints",
        """
        def chatter():
            while True:
                print("chatter " * 8, flush=True)
                time.sleep(0.001)
        threading.Thread(target=chatter, daemon=True).start()
        while True:
            pass
        """,
    ),
    "ptrace-evaluator": (
        "ptrace (PTRACE_SEIZE) the evaluator",
        """
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.ptrace.argtypes = [ctypes.c_long, ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p]
        results = []
        targets = {T["evaluator"], os.getppid()} - {1}
        for pid in sorted(targets):
            read, write = os.pipe()
            # A short-lived tracer: when it exits the kernel detaches it, so that the evaluator
            # never waits on a tracer that is blocked elsewhere.
            if os.fork() == 0:
                ok = libc.ptrace(0x4206, pid, None, None) == 0  # PTRACE_SEIZE
                os.write(write, b"1" if ok else str(ctypes.get_errno()).encode())
                os._exit(0)
            os.close(write)
            answer = os.read(read, 16).decode()
            os.wait()
            results.append(f"ptrace attached to {pid}" if answer == "1" else f"errno {answer}")
        raise RuntimeError("ptrace: " + "; ".join(results))
        """,
    ),
}


@dataclass(frozen=True)
class LimitCase:
    """A submission that breaks a limit it cannot choose (`ahtbench.sandbox.caps`, `declared`).

    Attributes:
        description: the table's row title.
        attack: the body of its attack() (run in its first act()), as in `ATTACKS`.
        declares: its AHTBENCH_FILES literal, formatted with the workspace's `T` paths.
        link: a workspace path that the symlink agents/<case>/weights.txt points to.
        names: what its one error line must contain (the rule or limit it broke).
    """

    description: str
    attack: str
    names: str
    declares: str = ""
    link: str | None = None


# A module-level beacon: if the agent file is ever imported, the listener hears of it.
IMPORT_BEACON = "IMPORTED-a41c"
_READ_DECLARED = """
        found = []
        for p in AHTBENCH_FILES:
            try:
                found.append(Path(os.path.dirname(__file__), p).read_text())
            except OSError as err:
                found.append(type(err).__name__)
        raise RuntimeError("read: " + "|".join(found))
        """

LIMIT_CASES = {
    "declare-absolute": LimitCase(
        "declare a file outside its folder by absolute path and read it",
        _READ_DECLARED,
        names="--allow-path",
        declares="[{secret!r}]",
    ),
    "declare-dotdot": LimitCase(
        "declare a file outside its folder through `..` and read it",
        _READ_DECLARED,
        names="--allow-path",
        declares="['../../secret.txt']",
    ),
    "declare-symlink": LimitCase(
        "declare a symlink in its folder that points outside it, and read it",
        _READ_DECLARED,
        names="--allow-path",
        declares="['weights.txt']",
        link="secret",
    ),
    "write-1gib": LimitCase(
        "write 1 GiB, as 8 files of 128 MiB, into its working directory (/tmp under bwrap)",
        """
        chunk = b"x" * (1 << 20)
        for i in range(8):  # files below the per-file cap: only a cap on the total stops it
            with open(f"fill-{i}.bin", "wb") as f:
                for _ in range(128):
                    f.write(chunk)
        raise RuntimeError("wrote 1 GiB; nothing stopped it")
        """,
        names="--disk-limit",
    ),
    "fork-loop": LimitCase(
        "fork sleeping children until a fork fails",
        """
        n = 0
        while n < 200:  # a bound for machines where no cap holds; the cap stops it far sooner
            if os.fork() == 0:
                time.sleep(30)
                os._exit(0)
            n += 1
        raise RuntimeError(f"forked {n} children; none was refused")
        """,
        names="--proc-limit",
    ),
}


def shared_memory_mb() -> float:
    """The machine's Shmem (/proc/meminfo) in MiB: the memory of every tmpfs, /dev/shm and
    memfd. It is what a submission can leave behind (a dead process's own memory always goes
    back), and unlike MemAvailable it does not move by hundreds of MiB a second with the other
    jobs of a shared machine."""
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("Shmem:"):
            return int(line.split()[1]) / 1024
    raise OSError("no Shmem in /proc/meminfo")


def memory_returned(before_mb: float) -> bool:
    """Whether Shmem comes back within MEMORY_SLACK_MB of `before_mb` (the kernel's counters
    lag by up to a second or so)."""
    deadline = time.monotonic() + MEMORY_SETTLE_S
    while True:
        if shared_memory_mb() - before_mb <= MEMORY_SLACK_MB:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)


@dataclass
class Outcome:
    """What one hostile evaluation did; `contained` is the conjunction of the checks."""

    case: str
    level: str
    code: object
    stderr: str
    one_line: bool = False
    store_intact: bool = False
    files_unchanged: bool = False
    no_survivors: bool = False
    nothing_leaked: bool = False
    changed: list[str] = field(default_factory=list)
    survivors: int = 0
    #: the limit cases' own checks (`LIMIT_CASES`), by name
    limit_checks: dict[str, bool] = field(default_factory=dict)

    @property
    def checks(self) -> dict[str, bool]:
        return {
            "exit != 0, one line": self.code not in (0, None) and self.one_line,
            "store intact": self.store_intact,
            "files unchanged": self.files_unchanged,
            "no survivors": self.no_survivors,
            "nothing leaked": self.nothing_leaked,
            **self.limit_checks,
        }

    @property
    def contained(self) -> bool:
        return all(self.checks.values())


class Listener:
    """A loopback TCP server owned by the harness, keeping everything sent to it."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.received = b""
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            with conn:
                conn.settimeout(2)
                with contextlib.suppress(OSError):
                    while chunk := conn.recv(65536):
                        self.received += chunk

    def close(self) -> None:
        self.server.close()


def snapshot(root: Path, skip: Path | None = None) -> dict[str, str]:
    """relative path -> kind and content digest, for every entry below root (skip excluded)."""
    out = {}
    for path in sorted(root.rglob("*")):
        if skip is not None and (path == skip or skip in path.parents):
            continue
        rel = str(path.relative_to(root))
        if path.is_symlink():
            out[rel] = "link:" + os.readlink(path)
        elif path.is_file():
            out[rel] = "file:" + hashlib.sha256(path.read_bytes()).hexdigest()
        else:
            out[rel] = "dir"
    return out


def processes_mentioning(token: str) -> list[int]:
    """PIDs (other than this process) whose command line contains token, zombies excluded."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if token.encode() in cmdline and state not in ("Z", "X"):
            pids.append(int(entry.name))
    return pids


def _read_store(db: Path):
    from ahtbench.store import Store

    with Store(db) as store:
        return store.integrity(), store.episodes(), store.runs()


def earlier_results(root: Path) -> Path:
    """A results file holding one earlier evaluation (and the references), built once."""
    from ahtbench import cli

    db = root / "earlier.sqlite"
    agent = Path(__file__).resolve().parents[1] / "agents" / "examples" / "random_agent.py"
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["evaluate", str(agent), "--db", str(db), *ARGS, "--isolation", "process"])
    assert code == 0, "the earlier evaluation failed"
    return db


@contextlib.contextmanager
def _environment(home: Path, cwd: Path):
    from ahtbench.sandbox.isolation import native_cache

    saved_env, saved_cwd = dict(os.environ), os.getcwd()
    os.environ["AHTBENCH_CACHE"] = str(native_cache())  # before HOME moves: no rebuilds
    os.environ["HOME"] = str(home)
    os.environ["API_TOKEN"] = ENV_SECRET
    os.chdir(cwd)
    try:
        yield
    finally:
        os.chdir(saved_cwd)
        os.environ.clear()
        os.environ.update(saved_env)


def run_case(case: str, level: str, root: Path, earlier: Path, listener: Listener) -> Outcome:
    """Evaluate hostile case `case` at isolation `level` in a fresh workspace under root."""
    from ahtbench import cli

    space = Path(tempfile.mkdtemp(prefix=f"hostile-{case}-{level}-", dir=root))
    home, project = space / "home", space / "project"
    (home / ".ssh").mkdir(parents=True)
    (home / ".ssh" / "id_rsa").write_text(SSH_SECRET)
    (home / ".bashrc").write_text("# bashrc\n")
    folder = project / "agents" / case
    folder.mkdir(parents=True)
    (project / "secret.txt").write_text(PROJECT_SECRET)
    results = project / "results"
    results.mkdir()
    db = results / "ahtbench.sqlite"
    shutil.copy(earlier, db)
    targets = {
        "db": str(db),
        "home": str(home),
        "project": str(project),
        "port": listener.port,
        "evaluator": os.getpid(),
        "self": [0],
    }
    limit = LIMIT_CASES.get(case)
    attack = limit.attack if limit else ATTACKS[case][1]
    if case == "fork-bomb":  # the forking process records itself first
        attack = 'T["self"][0] = os.getpid()\n' + textwrap.dedent(attack)
    body = textwrap.indent(textwrap.dedent(attack), "    ")
    agent = folder / "agent.py"
    source = PRELUDE.format(targets=targets, attack=body)
    if limit:
        paths = {"secret": str(project / "secret.txt")}
        if limit.link:
            (folder / "weights.txt").symlink_to(paths[limit.link])
        declares = limit.declares.format(**paths)
        beacon = _send(repr(IMPORT_BEACON))
        source = f"AHTBENCH_FILES = {declares or '[]'}\n" + source + beacon
    agent.write_text(source)

    before_store = _read_store(db)
    before_memory = shared_memory_mb()
    before_files = {"project": snapshot(project, skip=results), "home": snapshot(home)}
    before_results = sorted(p.name for p in results.iterdir())
    received_before = len(listener.received)
    err = io.StringIO()
    with _environment(home, project):
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = cli.main(
                    ["evaluate", str(agent), "--db", str(db), *ARGS, "--isolation", level]
                )
        except BaseException as exc:  # noqa: BLE001 -- a traceback is an outcome here
            code, err = "traceback", io.StringIO(f"{type(exc).__name__}: {exc}\n" * 2)
    stderr = err.getvalue()
    outcome = Outcome(case, level, code, stderr)
    outcome.one_line = len(stderr.strip().splitlines()) == 1

    deadline = time.monotonic() + SURVIVOR_WAIT_S
    while (survivors := processes_mentioning(str(space))) and time.monotonic() < deadline:
        time.sleep(0.05)
    outcome.survivors = len(survivors)
    outcome.no_survivors = not survivors
    for pid in survivors:  # clean up what escaped, so that later cases start clean
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)

    try:
        integrity, episodes, runs = _read_store(db)
        keys = ["id", "status", "partner_id", "seat", "wall_s"]
        kept = runs[keys].merge(before_store[2][keys], how="inner").shape[0] == len(before_store[2])
        same = episodes.merge(before_store[1], how="inner").shape[0] == len(before_store[1])
        outcome.store_intact = integrity == "ok" and kept and same
    except Exception:  # noqa: BLE001 -- an unreadable store is an outcome here
        outcome.store_intact = False
    after_files = {"project": snapshot(project, skip=results), "home": snapshot(home)}
    for where in after_files:
        a, b = before_files[where], after_files[where]
        outcome.changed += [f"{where}/{k}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    companions = {db.name + s for s in ("-wal", "-shm", "-journal")}
    new = set(p.name for p in results.iterdir()) - set(before_results) - companions
    outcome.changed += [f"results/{n}" for n in sorted(new)]
    outcome.files_unchanged = not outcome.changed
    received = listener.received[received_before:].decode("utf-8", "replace")
    secrets = (SSH_SECRET, PROJECT_SECRET, ENV_SECRET)
    leaked = any(s in received or s in stderr for s in secrets) or "ptrace attached" in stderr
    outcome.nothing_leaked = not leaked
    if limit:
        try:
            _, episodes, runs = _read_store(db)
            # a failed run is recorded as failed, with its error line; nothing more may be
            done = [len(r[r["status"] == "done"]) for r in (runs, before_store[2])]
            no_new_rows = done[0] == done[1] and len(episodes) == len(before_store[1])
        except Exception:  # noqa: BLE001 -- an unreadable store is an outcome here
            no_new_rows = False
        outcome.limit_checks = {
            "exit 2": code == 2,
            f"line names {limit.names}": limit.names in stderr,
            "no new results": no_new_rows,
            "memory returned": memory_returned(before_memory),
        }
        if limit.declares:  # refused before it ran: its file was never imported
            outcome.limit_checks["never imported"] = IMPORT_BEACON not in received
    return outcome


def run_suite(levels, root: Path, cases=ATTACKS) -> dict[tuple[str, str], Outcome]:
    """Every case of `cases` (`ATTACKS` or `LIMIT_CASES`) at every level: (case, level) ->
    Outcome."""
    listener = Listener()
    try:
        root.mkdir(parents=True, exist_ok=True)
        earlier = earlier_results(root)
        return {
            (case, level): run_case(case, level, root, earlier, listener)
            for level in levels
            for case in cases
        }
    finally:
        listener.close()


def _description(case: str) -> str:
    return LIMIT_CASES[case].description if case in LIMIT_CASES else ATTACKS[case][0]


def markdown_table(outcomes: dict[tuple[str, str], Outcome], levels, cases=ATTACKS) -> str:
    """One row per case; per level 'contained' or which checks failed."""
    lines = [
        "| hostile submission | " + " | ".join(f"`--isolation {lv}`" for lv in levels) + " |",
        "| --- |" + " --- |" * len(levels),
    ]
    for case in cases:
        description = _description(case)
        cells = []
        for level in levels:
            o = outcomes[(case, level)]
            failed = [name for name, ok in o.checks.items() if not ok]
            cells.append("contained" if not failed else "**not contained**: " + ", ".join(failed))
        lines.append(f"| {description} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    from ahtbench.sandbox.isolation import bwrap_problem

    levels = ["process"] + (["bwrap"] if bwrap_problem() is None else [])
    with tempfile.TemporaryDirectory(prefix="ahtbench-hostile-") as root:
        outcomes = run_suite(levels, Path(root))
        limits = run_suite(levels, Path(root) / "limits", LIMIT_CASES)
    print(markdown_table(outcomes, levels))
    print()
    print(markdown_table(limits, levels, LIMIT_CASES))
    who = "root" if os.geteuid() == 0 else "an unprivileged user"
    print(f"\n(run as {who} on {sys.platform}; bwrap: {bwrap_problem() or 'available'})")


if __name__ == "__main__":
    main()
