"""Runs a submission in a process of its own and plays it through a narrow, checked channel.

The evaluator (parent) starts ``python -m ahtbench.sandbox`` (child) in a new session. They share
one memory file holding the observation batch and the action batch, and exchange a few bytes per
step over a pipe: ``A`` (act) from the parent, ``K`` (actions written) or ``E`` + message from the
child. Control messages (load a layout, reset) are JSON. The child sees only what an `Agent` is
given: the layout name, the number of games, a seed and observations; never partner ids, weights
or the results store.

Limits (`Limits`): a timeout for loading (import + make_agent) and for every reset/act call, a total
time budget for all calls, an address-space limit (RLIMIT_AS) and a cap on what the submission
prints (stdout and stderr are captured, not shown). Breaking any of them, raising, returning
invalid actions, or dying ends the evaluation with one `SubmissionError` line; the child's whole
process group is killed.

Threat model: a submission is code you chose to run, with your user's rights. The sandbox makes
results trustworthy against buggy or careless submissions (crashes, hangs, memory blow-ups, bad
actions, output floods cannot corrupt or fake stored results, and the agent cannot see who its
partner is through the API). It is not a security boundary: a hostile submission can read and write
your files, the results database included, and use the network. Run untrusted submissions inside a
container or VM.
"""

from __future__ import annotations

import json
import mmap
import os
import select
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahtbench.errors import UserError
from ahtbench.overcooked.engine import N_ACTIONS
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import observation_shape
from ahtbench.submission import Submission, SubmissionError, one_line

_ACT, _OK, _JSON, _ERROR, _REFUSED = b"A", b"K", b"J", b"E", b"F"
_WITH_BODY = (_JSON, _ERROR, _REFUSED)  # tag + 4-byte length + body; A and K are one byte
_MAX_BODY = 1 << 20
_ALIGN = 64
_OUTPUT_TAIL = 2000
STARTUP_S = 60.0


class _ChannelClosed(Exception):
    """The other end of the pipe is gone."""


def _write(fd: int, tag: bytes, body: bytes = b"") -> None:
    data = tag + struct.pack("<I", len(body)) + body if tag in _WITH_BODY else tag
    while data:
        data = data[os.write(fd, data) :]


def _read_exact(
    fd: int, n: int, poller: select.poll | None = None, deadline: float | None = None
) -> bytes | None:
    """n bytes from fd; None if the deadline passes first. Raises _ChannelClosed on EOF."""
    out = b""
    while len(out) < n:
        if poller is not None:
            left = max(0.0, deadline - time.perf_counter())
            if not poller.poll(left * 1000):
                return None
        chunk = os.read(fd, n - len(out))
        if not chunk:
            raise _ChannelClosed
        out += chunk
    return out


def _read_message(
    fd: int, poller: select.poll | None = None, deadline: float | None = None
) -> tuple[bytes, bytes] | None:
    """(tag, body) of the next message; None on timeout. Raises _ChannelClosed on EOF."""
    tag = _read_exact(fd, 1, poller, deadline)
    if tag is None or tag not in _WITH_BODY:
        return None if tag is None else (tag, b"")
    header = _read_exact(fd, 4, poller, deadline)
    if header is None:
        return None
    (size,) = struct.unpack("<I", header)
    if size > _MAX_BODY:
        raise _ChannelClosed
    body = _read_exact(fd, size, poller, deadline)
    return None if body is None else (tag, body)


@dataclass(frozen=True)
class Limits:
    """What a submission may use; breaking a limit ends its evaluation.

    Attributes:
        load_s: seconds to import the submission and make its agent for one layout.
        call_s: seconds for one reset() or act() call.
        total_s: seconds for all calls of one sandbox process together (loads included).
        memory_mb: address-space limit (RLIMIT_AS) of the submission process, in MiB.
        output_bytes: bytes the submission may print to stdout and stderr together.
    """

    load_s: float = 120.0
    call_s: float = 30.0
    total_s: float = 3600.0
    memory_mb: int = 4096
    output_bytes: int = 1 << 20


def _action_offset(n_games: int, shape: tuple[int, ...]) -> int:
    obs_bytes = n_games * int(np.prod(shape))
    return -(-obs_bytes // _ALIGN) * _ALIGN


def _memory_file() -> int:
    if hasattr(os, "memfd_create"):
        return os.memfd_create("ahtbench-sandbox")
    fd, name = tempfile.mkstemp(prefix="ahtbench-sandbox-")
    os.unlink(name)
    return fd


class Sandbox:
    """Parent side: one submission process; `agent(layout)` gives an `Agent` that plays through it.

    Use as a context manager, or call `close()`; both kill the process.
    """

    def __init__(self, submission: Submission, limits: Limits = Limits()) -> None:
        self.submission = submission
        self.limits = limits
        self.time_used = 0.0
        self.inputs: set[str] = set()
        self._loaded: set[str] = set()
        self._proc: subprocess.Popen | None = None
        self._output = bytearray()
        self._output_total = 0
        self._flooded = False
        self._n_games = 0
        self._shape: tuple[int, ...] = ()
        self._start()

    # -- process lifetime ------------------------------------------------------------------------

    def _start(self) -> None:
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        self._mem_fd = _memory_file()
        self._mem_size = 0
        self._map: mmap.mmap | None = None
        env = dict(os.environ)
        # The evaluator already keeps a core busy; a submission's math libraries get the other.
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            env.setdefault(var, "1")
        package_root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
        config = {
            "read_fd": to_child_r,
            "write_fd": from_child_w,
            "mem_fd": self._mem_fd,
            "memory_mb": self.limits.memory_mb,
            "path": str(self.submission.path),
            "kind": self.submission.kind,
            "layouts": self.submission.layouts,
        }
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "ahtbench.sandbox", json.dumps(config)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            pass_fds=(to_child_r, from_child_w, self._mem_fd),
            start_new_session=True,
            env=env,
        )
        os.close(to_child_r)
        os.close(from_child_w)
        self._send_fd, self._recv_fd = to_child_w, from_child_r
        self._poller = select.poll()
        self._poller.register(from_child_r, select.POLLIN)
        self._drain = threading.Thread(target=self._drain_output, daemon=True)
        self._drain.start()
        # Start-up runs only ahtbench's own code: it has a fixed limit and uses no budget.
        self._reply("start-up", STARTUP_S, budgeted=False)

    def _drain_output(self) -> None:
        """Read what the submission prints (keeping the tail) and kill it past the cap."""
        stream = self._proc.stdout
        try:
            while chunk := stream.read1(1 << 16):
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
        if proc is not None and proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                proc.kill()

    def close(self) -> None:
        """Stop the submission process (and anything it started) and release the channel."""
        if self._proc is None:
            return
        self._kill()
        self._proc.wait()
        self._drain.join(timeout=5)
        os.close(self._send_fd)
        os.close(self._recv_fd)
        self._proc.stdout.close()
        os.close(self._mem_fd)
        self._proc = None

    def __enter__(self) -> Sandbox:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    # -- errors ----------------------------------------------------------------------------------

    def _fail(self, message: str) -> SubmissionError:
        self.close()
        return SubmissionError(f"{self.submission.describe()}: {message}")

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

    def _reply(self, phase: str, timeout: float, budgeted: bool = True) -> dict | None:
        """Wait for the child's answer; None for an act acknowledgement, else its JSON dict."""
        wait = min(timeout, self.limits.total_s - self.time_used) if budgeted else timeout
        start = time.perf_counter()
        try:
            message = _read_message(self._recv_fd, self._poller, start + max(wait, 0.0))
        except (_ChannelClosed, OSError):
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
        if tag == _OK:
            return None
        if tag == _JSON:
            return json.loads(body)
        if tag == _ERROR:
            raise self._fail(body.decode("utf-8", "replace"))
        if tag == _REFUSED:  # the loader's own complaint, already a full sentence
            self.close()
            raise SubmissionError(body.decode("utf-8", "replace"))
        raise self._fail(f"the submission process sent an unexpected message during {phase}")

    def _request(self, phase: str, timeout: float, tag: bytes, body: bytes = b"") -> dict | None:
        if self._proc is None:
            raise SubmissionError(f"{self.submission.describe()}: the sandbox is closed")
        try:
            _write(self._send_fd, tag, body)
        except OSError:
            raise self._death(phase) from None
        return self._reply(phase, timeout)

    def _control(self, phase: str, timeout: float, **message) -> dict:
        return self._request(phase, timeout, _JSON, json.dumps(message).encode()) or {}

    # -- the Agent operations --------------------------------------------------------------------

    def load(self, layout: str) -> None:
        """Import the submission (once) and make its agent for `layout`."""
        if layout in self._loaded:
            return
        phase = f"make_agent({layout!r})" if self._loaded else f"import + make_agent({layout!r})"
        reply = self._control(phase, self.limits.load_s, op="load", layout=layout)
        self.inputs.update(reply.get("inputs", []))
        self._loaded.add(layout)

    def reset(self, layout: str, n_games: int, seed: int) -> None:
        """Start `n_games` new games of `layout` for the submission's agent of that layout."""
        self.load(layout)
        shape = observation_shape(get_layout(layout))
        offset = _action_offset(n_games, shape)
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
                (passing parts saves a copy).
        """
        if self._proc is None:
            raise SubmissionError(f"{self.submission.describe()}: the sandbox is closed")
        start = 0
        for part in parts:
            stop = start + len(part)
            if part.shape[1:] != self._shape[1:] or stop > self._shape[0]:
                raise ValueError(f"observations {part.shape} do not fit the batch {self._shape}")
            np.copyto(self._obs[start:stop], part)
            start = stop
        if start != self._shape[0]:
            raise ValueError(f"observations for {start} games; the batch has {self._shape[0]}")
        try:
            _write(self._send_fd, _ACT)
        except OSError:
            raise self._death("act()") from None

    def receive_act(self) -> np.ndarray:
        """(B,) int64 actions for the batch given to `send_act`."""
        self._reply("act()", self.limits.call_s)
        actions = self._actions.copy()
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise self._fail("wrote invalid actions to the shared action buffer")
        return actions

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.send_act(obs)
        return self.receive_act()

    def agent(self, layout: str) -> SandboxAgent:
        """The submission's agent for `layout`, as an `Agent`."""
        return SandboxAgent(self, layout)


class SandboxAgent:
    """An `Agent` view of one layout's agent in a `Sandbox` (send_act/receive_act overlap work)."""

    def __init__(self, sandbox: Sandbox, layout: str) -> None:
        self.sandbox = sandbox
        self.layout = layout

    def reset(self, n_games: int, seed: int) -> None:
        self.sandbox.reset(self.layout, n_games, seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.sandbox.act(obs)

    def send_act(self, *parts: np.ndarray) -> None:
        self.sandbox.send_act(*parts)

    def receive_act(self) -> np.ndarray:
        return self.sandbox.receive_act()


# -- the child process -----------------------------------------------------------------------------


def _limit_child(memory_mb: int) -> None:
    import resource

    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        try:
            ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
        except (OSError, AttributeError):
            pass
    if os.getppid() == 1:  # the evaluator is already gone
        os._exit(1)
    limit = memory_mb * (1 << 20)
    for what in (resource.RLIMIT_AS, resource.RLIMIT_CORE):
        try:
            resource.setrlimit(what, (0 if what == resource.RLIMIT_CORE else limit,) * 2)
        except (ValueError, OSError):
            pass


class _Recorder:
    """Audit hook: the files the submission opens while loading (checkpoints, helper modules)."""

    def __init__(self) -> None:
        self.active = False
        self.paths: set[str] = set()

    def __call__(self, event: str, args: tuple) -> None:
        if self.active and event == "open" and isinstance(args[0], str | bytes | os.PathLike):
            self.paths.add(os.fsdecode(args[0]))

    def user_files(self) -> list[str]:
        """Opened regular files outside Python, site-packages and ahtbench itself."""
        import sysconfig

        skip = {
            sys.prefix,
            sys.base_prefix,
            sys.exec_prefix,
            str(Path(__file__).parent),
            *sysconfig.get_paths().values(),
            "/proc",
            "/dev",
            "/sys",
            "/usr/lib",
            "/usr/share",
            "/etc",
        }
        skip = {os.path.realpath(s) + os.sep for s in skip if s}
        out = set()
        for p in self.paths:
            real = os.path.realpath(p)
            if (
                os.path.isfile(real)
                and not any(real.startswith(s) for s in skip)
                and "__pycache__" not in real
            ):
                out.add(real)
        return sorted(out)


def _describe(err: BaseException, path: Path, memory_mb: int) -> str:
    import traceback

    if isinstance(err, SystemExit):
        return f"called sys.exit({err.code!r})"
    frames = traceback.extract_tb(err.__traceback__)
    own = [f for f in frames if Path(f.filename).resolve().parent == path.parent]
    frame = (own or frames or [None])[-1]
    where = f" ({Path(frame.filename).name}:{frame.lineno})" if frame else ""
    text = str(err) or "(no message)"
    if isinstance(err, MemoryError):
        text = f"out of memory (the sandbox allows {memory_mb} MiB of address space)"
    return f"raised {type(err).__name__}: {text}{where}"


def _child(config: dict) -> None:
    from ahtbench.rollout import InvalidActionError, validate_actions
    from ahtbench.submission import load_factory

    read_fd, write_fd = config["read_fd"], config["write_fd"]
    mem_fd = config["mem_fd"]
    path = Path(config["path"])
    sub = Submission(path, config["kind"], "", tuple(config["layouts"] or ()) or None)
    recorder = _Recorder()
    sys.addaudithook(recorder)
    agents: dict[str, object] = {}
    factory = None
    agent = obs = actions = None
    n_games = 0
    mapped = None
    phase = "start-up"
    _write(write_fd, _JSON, b'{"ready": true}')
    while True:
        try:
            tag, body = _read_message(read_fd)
        except (_ChannelClosed, OSError):
            return
        try:
            if tag == _ACT:
                phase = "act()"
                result = agent.act(obs)
                actions[:] = validate_actions(result, n_games, "act()")
                _write(write_fd, _OK)
                continue
            request = json.loads(body)
            if request["op"] == "load":
                recorder.active = True
                try:
                    if factory is None:
                        phase = "import"
                        factory = load_factory(sub)
                    phase = f"make_agent({request['layout']!r})"
                    agents[request["layout"]] = factory(request["layout"])
                finally:
                    recorder.active = False
                reply = {"inputs": recorder.user_files()}
            elif request["op"] == "reset":
                phase = "reset()"
                if mapped is None or len(mapped) < request["size"]:
                    mapped = mmap.mmap(mem_fd, request["size"])
                n_games, shape = request["n"], tuple(request["shape"])
                obs = np.ndarray((n_games, *shape), np.uint8, mapped, 0)
                actions = np.ndarray((n_games,), np.int64, mapped, _action_offset(n_games, shape))
                agent = agents[request["layout"]]
                _seed_globals(request["seed"])
                agent.reset(n_games, request["seed"])
                reply = {}
            else:
                raise ValueError(f"unknown request {request['op']!r}")
            _write(write_fd, _JSON, json.dumps(reply).encode())
        except InvalidActionError as err:
            _write(write_fd, _ERROR, one_line(err).encode())
        except BaseException as err:  # noqa: BLE001 -- everything the submission does is reported
            if isinstance(err, UserError) and phase.startswith(("import", "make_agent")):
                # the loader's own complaint (no factory, bad checkpoint): already a sentence
                _write(write_fd, _REFUSED, one_line(err).encode())
            else:
                text = f"{phase} {_describe(err, path, config['memory_mb'])}"
                _write(write_fd, _ERROR, one_line(text).encode())


def _seed_globals(seed: int) -> None:
    """Seed the global RNGs too, so agents that use them are reproducible run by run."""
    import random

    random.seed(seed)
    np.random.seed(seed % (1 << 32))
    if "torch" in sys.modules:
        sys.modules["torch"].manual_seed(seed)


def main(argv: list[str]) -> None:
    config = json.loads(argv[0])
    _limit_child(config["memory_mb"])
    _child(config)
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])
