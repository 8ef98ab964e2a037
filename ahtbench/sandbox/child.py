"""The submission's side of a sandbox: ``python -m ahtbench.sandbox CONFIG`` loads and plays it.

It limits itself (address space, file size, no core dumps, under bwrap run by an ordinary user
its processes; it dies with the evaluator), imports the submission,
and answers the evaluator's requests over `ahtbench.sandbox.channel`; whatever the submission
raises becomes one error line for the evaluator. An audit hook records the files it opens while
loading, so that they become part of the submission's fingerprint.
"""

from __future__ import annotations

import json
import mmap
import os
import signal
import sys
from pathlib import Path

import numpy as np

from ahtbench.errors import UserError
from ahtbench.sandbox import channel
from ahtbench.sandbox.inputs import InputRecorder
from ahtbench.submission import Submission, one_line


def _in_user_namespace() -> bool:
    """Whether this process runs in a user namespace other than the machine's first one."""
    try:
        first = Path("/proc/self/uid_map").read_text().split()
    except OSError:
        return False
    return first[:3] != ["0", "0", "4294967295"]


def _limit_child(config: dict) -> dict:
    """Limit this process (and so the submission and all it starts); returns what it enforced."""
    import resource

    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig, pr_set_child_subreaper = 1, 36
        try:
            prctl = ctypes.CDLL(None, use_errno=True).prctl
            prctl(pr_set_pdeathsig, signal.SIGKILL)
            # Orphans of what the submission starts (daemons, double forks) become our children
            # instead of init's, so that the evaluator finds and kills them with us.
            prctl(pr_set_child_subreaper, 1)
        except (OSError, AttributeError):
            pass
    # the evaluator is already gone (in bwrap's PID namespace, 1 is bwrap's init, our parent)
    if os.getppid() == 1 and not config.get("pid_namespace", False):
        os._exit(1)
    # A file written past the disk limit fails with EFBIG instead of killing us with SIGXFSZ,
    # so that the submission's error line can name the limit.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    limits = [
        (resource.RLIMIT_AS, config["memory_mb"] << 20),
        (resource.RLIMIT_CORE, 0),
        (resource.RLIMIT_FSIZE, config["disk_mb"] << 20),
    ]
    # Only inside a user namespace does RLIMIT_NPROC count the submission's tasks alone
    # (`ahtbench.sandbox.caps`); the parent asks for it only under bwrap.
    nproc = config.get("nproc_rlimit", False) and _in_user_namespace()
    if nproc:
        limits.append((resource.RLIMIT_NPROC, config["max_processes"]))
    for what, limit in limits:
        try:
            resource.setrlimit(what, (limit, limit))
        except (ValueError, OSError):
            if what == resource.RLIMIT_NPROC:
                nproc = False
    return {"ready": True, "nproc_rlimit": nproc}


def _describe(err: BaseException, path: Path, config: dict) -> str:
    import errno
    import traceback

    if isinstance(err, SystemExit):
        return f"called sys.exit({err.code!r})"
    frames = traceback.extract_tb(err.__traceback__)
    own = [f for f in frames if Path(f.filename).resolve().parent == path.parent]
    frame = (own or frames or [None])[-1]
    where = f" ({Path(frame.filename).name}:{frame.lineno})" if frame else ""
    text = str(err) or "(no message)"
    if isinstance(err, MemoryError):
        text = (
            f"out of memory (the sandbox allows {config['memory_mb']} MiB of address space: "
            "the --memory-limit)"
        )
    elif isinstance(err, ImportError) and "failed to map segment" in text:
        # the dynamic loader's words for an mmap refused by RLIMIT_AS
        text = (
            f"{text} (out of address space? the sandbox allows {config['memory_mb']} MiB: "
            "the --memory-limit)"
        )
    elif isinstance(err, OSError) and err.errno == errno.ENOSPC:
        text = (
            f"{text} (its /tmp, $HOME and working directory hold {config['disk_mb']} MiB "
            "together: the --disk-limit)"
        )
    elif isinstance(err, OSError) and err.errno == errno.EFBIG:
        text = f"{text} (no file it writes may pass {config['disk_mb']} MiB: the --disk-limit)"
    return f"raised {type(err).__name__}: {text}{where}"


def _child(config: dict) -> None:
    from ahtbench.rollout import InvalidActionError, validate_actions
    from ahtbench.submission import load_factory

    read_fd, write_fd = config["read_fd"], config["write_fd"]
    mem_fd = config["mem_fd"]
    path = Path(config["path"])
    layouts = tuple(config["layouts"] or ()) or None
    sub = Submission(path, config["kind"], "", layouts, agent_seed=config.get("agent_seed"))
    recorder = InputRecorder(os.getcwd(), (str(path.parent), *config.get("files", ())))
    sys.addaudithook(recorder)
    agents: dict[str, object] = {}
    factory = None
    agent = obs = actions = None
    n_games = 0
    mapped = None
    phase = "start-up"
    channel.write(write_fd, channel.JSON, json.dumps(config["enforced"]).encode())
    while True:
        try:
            tag, body = channel.read_message(read_fd)
        except (channel.ChannelClosed, OSError):
            return
        try:
            if tag == channel.ACT:
                phase = "act()"
                result = agent.act(obs)
                actions[:] = validate_actions(result, n_games, "act()")
                channel.write(write_fd, channel.OK)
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
                actions = np.ndarray(
                    (n_games,), np.int64, mapped, channel.action_offset(n_games, shape)
                )
                agent = agents[request["layout"]]
                _seed_globals(request["seed"])
                agent.reset(n_games, request["seed"])
                reply = {}
            else:
                raise ValueError(f"unknown request {request['op']!r}")
            channel.write(write_fd, channel.JSON, json.dumps(reply).encode())
        except InvalidActionError as err:
            channel.write(write_fd, channel.ERROR, one_line(err).encode())
        except BaseException as err:  # noqa: BLE001 -- everything the submission does is reported
            if isinstance(err, UserError) and phase.startswith(("import", "make_agent")):
                # the loader's own complaint (no factory, bad checkpoint): already a sentence
                channel.write(write_fd, channel.REFUSED, one_line(err).encode())
            else:
                text = f"{phase} {_describe(err, path, config)}"
                channel.write(write_fd, channel.ERROR, one_line(text).encode())


def _seed_globals(seed: int) -> None:
    """Seed the global RNGs too, so agents that use them are reproducible run by run."""
    import random

    random.seed(seed)
    np.random.seed(seed % (1 << 32))
    if "torch" in sys.modules:
        sys.modules["torch"].manual_seed(seed)


def main(argv: list[str]) -> None:
    config = json.loads(argv[0])
    config["enforced"] = _limit_child(config)
    _child(config)
    sys.stdout.flush()
    os._exit(0)
