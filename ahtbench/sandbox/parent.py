"""The evaluator's side of a sandbox: starts the submission process and plays it as an `Agent`.

The evaluator (parent) starts ``python -m ahtbench.sandbox`` (child, `ahtbench.sandbox.child`) in a
new session and a fresh temporary working directory, under bubblewrap at the ``bwrap`` level
(`ahtbench.sandbox.isolation`). They talk over `ahtbench.sandbox.channel`. The child sees only what
an `Agent` is given: the layout name, the number of games, a seed and observations; never partner
ids, weights or the results store.

Breaking a limit (`Limits`), raising, returning invalid actions, or dying ends the evaluation with
one `SubmissionError` line; the child's whole process group (under bwrap: its PID namespace) is
killed.
"""

from __future__ import annotations

import contextlib
import json
import mmap
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ahtbench.overcooked.engine import N_ACTIONS
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import observation_shape
from ahtbench.sandbox import caps, channel, isolation
from ahtbench.sandbox.base import SandboxBase
from ahtbench.sandbox.declared import check_declared_files
from ahtbench.sandbox.limits import DEFAULT_LIMITS, Limits
from ahtbench.submission import Submission, SubmissionError, one_line

_OUTPUT_TAIL = 2000
STARTUP_S = 60.0
_NAMESPACE_EXIT_S = 10.0


class Sandbox(SandboxBase):
    """Parent side: one submission process; `agent(layout)` gives an `Agent` that plays through it.

    Use as a context manager, or call `close()`; both kill the process.
    """

    def __new__(cls, submission: Submission, limits: Limits = DEFAULT_LIMITS):
        if cls is Sandbox and limits.isolation == "none":
            from ahtbench.sandbox.in_process import InProcessSandbox

            return InProcessSandbox(submission, limits)  # not a Sandbox: __init__ is not rerun
        return super().__new__(cls)

    def __init__(self, submission: Submission, limits: Limits = DEFAULT_LIMITS) -> None:
        self.submission = submission
        self.limits = limits
        self.isolation, self.warning = isolation.resolve(limits.isolation)
        check_declared_files(submission, limits.allowed_paths)  # before anything of it runs
        self.process_cap: str | None = None  # how --proc-limit holds: "cgroup", "rlimit", None
        self.unenforced: list[str] = []  # the limits this sandbox cannot hold, in words
        self._cap: caps.ProcessCap | None = None
        self.time_used = 0.0
        self.inputs: set[str] = set()
        self._loaded: set[str] = set()
        # loads sent ahead (`prefetch`), answered in order: (layout, phase, time sent)
        self._pending: list[tuple[str, str, float]] = []
        self._proc: subprocess.Popen | None = None
        self._workdir: str | None = None
        self._namespace_pid: int | None = None
        self._output = bytearray()
        self._output_total = 0
        self._flooded = False
        self._closing = False
        self._n_games = 0
        self._shape: tuple[int, ...] = ()
        self._obs: np.ndarray | None = None
        self._start()

    # -- process lifetime ------------------------------------------------------------------------

    def _start(self) -> None:
        if self.isolation == "bwrap":
            isolation.check_folder(self.submission.path.parent)
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        self._mem_fd = channel.memory_file()
        self._mem_size = 0
        self._map: mmap.mmap | None = None
        env = dict(os.environ)
        # The evaluator already keeps a core busy; a submission's math libraries get the other.
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            env.setdefault(var, "1")
        package_root = Path(__file__).resolve().parents[2]
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(package_root), env.get("PYTHONPATH")) if p
        )
        # Never the user's working directory, where a relative path would reach their files.
        self._workdir = tempfile.mkdtemp(prefix="ahtbench-submission-")
        env["PWD"] = self._workdir
        config = {
            "read_fd": to_child_r,
            "write_fd": from_child_w,
            "mem_fd": self._mem_fd,
            "memory_mb": self.limits.memory_mb,
            "disk_mb": self.limits.disk_mb,
            "max_processes": self.limits.max_processes,
            "path": str(self.submission.path),
            "kind": self.submission.kind,
            "layouts": self.submission.layouts,
            "files": [str(f) for f in self.submission.files],
            "agent_seed": self.submission.agent_seed,
            "pid_namespace": self.isolation == "bwrap",
        }
        self.process_cap = caps.process_cap(self.isolation)
        config["nproc_rlimit"] = self.process_cap == "rlimit"
        command = [sys.executable, "-m", "ahtbench.sandbox", json.dumps(config)]
        fds = [to_child_r, from_child_w, self._mem_fd]
        info_r = None
        if self.isolation == "bwrap":
            info_r, info_w = os.pipe()
            fds.append(info_w)
            env = isolation.sandbox_environment(env)
            env["AHTBENCH_CACHE"] = str(isolation.native_cache())
            prefix = isolation.bwrap_prefix(
                package_root,
                self.submission.path.parent,
                self.submission.files,
                self.limits.disk_mb,
                info_w,
            )
            command = prefix + command
        if self.process_cap == "cgroup":
            try:
                self._cap = caps.ProcessCap(self.limits.max_processes)
                command = self._cap.wrap(command)
            except OSError:  # e.g. the cgroup tree went read-only since the probe
                self.process_cap = None
        try:
            self._proc = subprocess.Popen(
                command,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                pass_fds=fds,
                start_new_session=True,
                cwd=self._workdir,
                env=env,
            )
        except OSError as err:
            for fd in (to_child_w, from_child_r, self._mem_fd, info_r):
                if fd is not None:
                    os.close(fd)
            shutil.rmtree(self._workdir, ignore_errors=True)
            if self._cap is not None:
                self._cap.close()
            raise SubmissionError(
                f"{self.submission.describe()}: cannot start its process ({err})"
            ) from None
        finally:
            for fd in fds[:2] + fds[3:]:
                os.close(fd)
        self._send_fd, self._recv_fd = to_child_w, from_child_r
        self._poller = select.poll()
        self._poller.register(from_child_r, select.POLLIN)
        self._drain = threading.Thread(target=self._drain_output, daemon=True)
        self._drain.start()
        if info_r is not None:  # bwrap writes it before it starts the submission process
            self._namespace_pid = _read_child_pid(info_r)
        # Start-up runs only ahtbench's own code: it has a fixed limit and uses no budget.
        ready = self._reply("start-up", STARTUP_S, budgeted=False) or {}
        if self.process_cap == "rlimit" and not ready.get("nproc_rlimit"):
            self.process_cap = None  # e.g. a setuid bwrap without a user namespace
        self.unenforced = caps.unenforced(self.isolation, self.process_cap)

    def _drain_output(self) -> None:
        """Read what the submission prints (keeping the tail) and kill it past the cap.

        Polls, so that close() can stop it while a process the submission started still holds
        the pipe open."""
        fd = self._proc.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        try:
            while not self._closing:
                if not poller.poll(100):
                    continue
                chunk = os.read(fd, 1 << 16)
                if not chunk:
                    return
                self._output_total += len(chunk)
                self._output += chunk
                del self._output[:-_OUTPUT_TAIL]
                if self._output_total > self.limits.output_bytes and not self._flooded:
                    self._flooded = True
                    self._kill()
        except (OSError, ValueError):  # the stream was closed under us by close()
            pass

    def _kill(self) -> None:
        proc = self._proc
        if proc is None:
            return
        # Only while it is alive (and not reaped): a reaped PID may belong to someone else now.
        if proc.poll() is None and self.isolation == "process":  # bwrap's PID namespace does it
            _kill_tree(proc.pid)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if proc.poll() is None:
            proc.kill()

    def close(self) -> None:
        """Stop the submission process (and anything it started) and release the channel."""
        if self._proc is None:
            return
        self._kill()
        self._proc.wait()
        if self._namespace_pid is not None:
            # bwrap's init dies with bwrap, and the kernel kills the whole PID namespace with it;
            # wait for that, so that nothing the submission started outlives the evaluation.
            _wait_exited(self._namespace_pid, _NAMESPACE_EXIT_S)
            self._namespace_pid = None
        if self._cap is not None:  # kills whatever of it is left (at the process level, too)
            self._cap.close()
            self._cap = None
        self._closing = True
        self._drain.join(timeout=5)
        os.close(self._send_fd)
        os.close(self._recv_fd)
        self._proc.stdout.close()
        os.close(self._mem_fd)
        self._proc = None
        shutil.rmtree(self._workdir, ignore_errors=True)

    # -- errors ----------------------------------------------------------------------------------

    def _fail(self, message: str) -> SubmissionError:
        if self._at_process_limit():  # a refused fork explains many a later failure
            message += (
                f"; its processes and threads had reached the --proc-limit of "
                f"{self.limits.max_processes}"
            )
        self.close()
        return SubmissionError(f"{self.submission.describe()}: {message}")

    def _at_process_limit(self) -> bool:
        """Whether the submission's processes and threads have hit --proc-limit (the cgroup
        counts refusals; under RLIMIT_NPROC its PID namespace is full)."""
        if self._cap is not None:
            return self._cap.reached()
        if self.process_cap == "rlimit" and self._namespace_pid is not None:
            pids = [self._namespace_pid, *_descendants(self._namespace_pid)]
            return sum(_task_count(pid) for pid in pids) >= self.limits.max_processes
        return False

    def _death(self, phase: str) -> SubmissionError:
        rc = None
        if self._proc is not None:
            try:
                rc = self._proc.wait(timeout=2)
            except subprocess.TimeoutExpired:  # alive but has closed its end of the channel
                self._kill()
                rc = self._proc.wait()
        self._drain.join(timeout=5)
        if self._flooded:
            return self._fail(
                f"printed more than {self.limits.output_bytes} bytes during {phase} "
                "(stdout and stderr are captured, not shown); print less"
            )
        if rc is not None and rc > 128 and self.isolation == "bwrap":
            rc = 128 - rc  # bwrap exits with 128 + the signal that killed the submission
        if rc is not None and rc < 0:
            try:
                what = f"was killed by {signal.Signals(-rc).name}"
            except ValueError:
                what = f"was killed by signal {-rc}"
        else:
            what = f"exited with code {rc}"
        tail = self._output.decode("utf-8", "replace").strip().splitlines()
        last = f"; last output: {one_line(tail[-1], 160)}" if tail else ""
        return self._fail(f"the submission process {what} during {phase}{last}")

    # -- the channel -----------------------------------------------------------------------------

    def _reply(
        self, phase: str, timeout: float, budgeted: bool = True, since: float | None = None
    ) -> dict | None:
        """Wait for the child's answer; None for an act acknowledgement, else its JSON dict.

        `since` (default: now) is when the child started on the request: the timeout and the
        budget count from then."""
        start = time.perf_counter() if since is None else since
        wait = min(timeout, self.limits.total_s - self.time_used) if budgeted else timeout
        try:
            message = channel.read_message(self._recv_fd, self._poller, start + max(wait, 0.0))
        except (channel.ChannelClosed, OSError):
            raise self._death(phase) from None
        finally:
            if budgeted:
                self.time_used += time.perf_counter() - start
        if message is None:
            if self._proc.poll() is not None or self._flooded:
                raise self._death(phase)
            if wait < timeout:
                raise self._fail(
                    f"used up its total time budget of {self.limits.total_s:g} s during {phase}"
                )
            raise self._fail(f"{phase} did not return within {timeout:g} s")
        tag, body = message
        if tag == channel.OK:
            return None
        if tag == channel.JSON:
            return json.loads(body)
        if tag == channel.ERROR:
            raise self._fail(body.decode("utf-8", "replace"))
        if tag == channel.REFUSED:  # the loader's own complaint, already a full sentence
            self.close()
            raise SubmissionError(body.decode("utf-8", "replace"))
        raise self._fail(f"the submission process sent an unexpected message during {phase}")

    def _request(self, phase: str, timeout: float, tag: bytes, body: bytes = b"") -> dict | None:
        if self._proc is None:
            raise SubmissionError(f"{self.submission.describe()}: the sandbox is closed")
        self._settle()  # the answers to loads sent ahead come first
        try:
            channel.write(self._send_fd, tag, body)
        except OSError:
            raise self._death(phase) from None
        return self._reply(phase, timeout)

    def _control(self, phase: str, timeout: float, **message) -> dict:
        return self._request(phase, timeout, channel.JSON, json.dumps(message).encode()) or {}

    # -- the Agent operations --------------------------------------------------------------------

    def _load_phase(self, layout: str) -> str:
        first = not self._loaded and not self._pending
        return f"import + make_agent({layout!r})" if first else f"make_agent({layout!r})"

    def load(self, layout: str) -> None:
        """Import the submission (once) and make its agent for `layout`."""
        self._settle()
        if layout in self._loaded:
            return
        reply = self._control(
            self._load_phase(layout), self.limits.load_s, op="load", layout=layout
        )
        self.inputs.update(reply.get("inputs", []))
        self._loaded.add(layout)

    def prefetch(self, *layouts: str) -> None:
        """Ask the submission to load `layouts` without waiting, so that its import (torch,
        often seconds) runs while the evaluator builds the partners; `load`, `reset` and
        every other request first collect the answers, with the same limits as `load`."""
        if self._proc is None:
            raise SubmissionError(f"{self.submission.describe()}: the sandbox is closed")
        for layout in layouts:
            if layout in self._loaded or any(p[0] == layout for p in self._pending):
                continue
            phase = self._load_phase(layout)
            message = json.dumps({"op": "load", "layout": layout}).encode()
            try:
                channel.write(self._send_fd, channel.JSON, message)
            except OSError:
                raise self._death(phase) from None
            self._pending.append((layout, phase, time.perf_counter()))

    def _settle(self) -> None:
        """Wait for the answers to the loads `prefetch` sent. The child answers one after the
        other, so each load's time (its limit, the budget) counts from the answer before it."""
        previous = None
        while self._pending:
            layout, phase, sent = self._pending.pop(0)
            since = sent if previous is None else max(sent, previous)
            reply = self._reply(phase, self.limits.load_s, since=since) or {}
            previous = time.perf_counter()
            self.inputs.update(reply.get("inputs", []))
            self._loaded.add(layout)

    def reset(self, layout: str, n_games: int, seed: int) -> None:
        """Start `n_games` new games of `layout` for the submission's agent of that layout."""
        self.load(layout)
        shape = observation_shape(get_layout(layout))
        offset = channel.action_offset(n_games, shape)
        size = offset + 8 * n_games
        if size > self._mem_size:
            os.ftruncate(self._mem_fd, size)
            self._map = mmap.mmap(self._mem_fd, size)
            self._mem_size = size
        self._obs = np.ndarray((n_games, *shape), np.uint8, self._map, 0)
        self._actions = np.ndarray((n_games,), np.int64, self._map, offset)
        self._n_games, self._shape = n_games, (n_games, *shape)
        self._control(
            "reset()",
            self.limits.call_s,
            op="reset",
            layout=layout,
            n=n_games,
            seed=int(seed),
            shape=list(shape),
            size=size,
        )

    def send_act(self, *parts: np.ndarray) -> None:
        """Hand one observation batch to the submission; `receive_act` collects its answer.

        Args:
            parts: (B_i, H, W, 26) uint8 arrays whose concatenation is the (B, H, W, 26) batch
                (passing parts saves a copy); none: the batch written into `obs_buffer()`.
        """
        if self._proc is None:
            raise SubmissionError(f"{self.submission.describe()}: the sandbox is closed")
        self._settle()
        if parts:
            start = 0
            for part in parts:
                stop = start + len(part)
                if part.shape[1:] != self._shape[1:] or stop > self._shape[0]:
                    raise ValueError(
                        f"observations {part.shape} do not fit the batch {self._shape}"
                    )
                np.copyto(self._obs[start:stop], part)
                start = stop
            if start != self._shape[0]:
                raise ValueError(f"observations for {start} games; the batch has {self._shape[0]}")
        try:
            channel.write(self._send_fd, channel.ACT)
        except OSError:
            raise self._death("act()") from None

    def obs_buffer(self) -> np.ndarray:
        if self._obs is None:
            raise RuntimeError("obs_buffer() before reset()")
        return self._obs  # the shared memory the submission process reads

    def receive_act(self) -> np.ndarray:
        """(B,) int64 actions for the batch given to `send_act`."""
        self._reply("act()", self.limits.call_s)
        actions = self._actions.copy()
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise self._fail("wrote invalid actions to the shared action buffer")
        return actions


def _read_child_pid(info_fd: int) -> int | None:
    """The host PID of bwrap's init in the new PID namespace, from bwrap's --info-fd JSON."""
    try:
        poller = select.poll()
        poller.register(info_fd, select.POLLIN)
        data = b""
        while poller.poll(1000) and (chunk := os.read(info_fd, 4096)):
            data += chunk
            try:
                return int(json.loads(data)["child-pid"])
            except (ValueError, KeyError):
                continue
        return None
    finally:
        os.close(info_fd)


def _wait_exited(pid: int, seconds: float) -> None:
    """Wait until `pid` has exited (gone or a zombie), at most `seconds`."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            return
        if stat.rsplit(")", 1)[1].split()[0] in ("Z", "X"):
            return
        time.sleep(0.01)


def _task_count(pid: int) -> int:
    """Threads of `pid` (0 where it is gone)."""
    try:
        return len(os.listdir(f"/proc/{pid}/task"))
    except OSError:
        return 0


def _descendants(root: int) -> list[int]:
    """PIDs of every process below `root` in the process tree (Linux /proc; else none)."""
    children: dict[int, list[int]] = {}
    try:
        entries = [e.name for e in os.scandir("/proc") if e.name.isdigit()]
    except OSError:
        return []
    for name in entries:
        try:
            with open(f"/proc/{name}/stat", "rb") as f:
                ppid = int(f.read().rsplit(b")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(name))
    found, todo = [], [root]
    while todo:
        kids = children.get(todo.pop(), [])
        found += kids
        todo += kids
    return found


def _kill_tree(root: int) -> None:
    """SIGKILL `root` and all its descendants, those that left its process group or session
    included (the submission process is their subreaper, so orphans stay below it).

    Everything found is stopped first, then the tree is read again, so that nothing forks
    between the last look and the kill."""
    stopped: set[int] = set()
    found = {root}
    for _ in range(100):
        for pid in found:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGSTOP)
        stopped |= found
        found = set(_descendants(root)) - stopped
        if not found:
            break
    for pid in stopped:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
