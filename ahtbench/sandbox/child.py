"""The submission's side of a sandbox: ``python -m ahtbench.sandbox CONFIG`` loads and plays it.

It limits itself (address space, no core dumps, dies with the evaluator), imports the submission,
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


def _limit_child(memory_mb: int, pid_namespace: bool) -> None:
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
    if os.getppid() == 1 and not pid_namespace:
        os._exit(1)
    limit = memory_mb * (1 << 20)
    for what in (resource.RLIMIT_AS, resource.RLIMIT_CORE):
        try:
            resource.setrlimit(what, (0 if what == resource.RLIMIT_CORE else limit,) * 2)
        except (ValueError, OSError):
            pass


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
    channel.write(write_fd, channel.JSON, b'{"ready": true}')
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
                text = f"{phase} {_describe(err, path, config['memory_mb'])}"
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
    _limit_child(config["memory_mb"], config.get("pid_namespace", False))
    _child(config)
    sys.stdout.flush()
    os._exit(0)
