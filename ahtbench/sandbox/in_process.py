"""The ``none`` isolation level: the submission runs inside the evaluator process.

For debugging your own agent only: its prints and tracebacks show, nothing limits its time or
memory, and it can do anything the evaluator can (the results store included). Its errors still
end the evaluation with one `SubmissionError` line, and its actions are checked the same way.
"""

from __future__ import annotations

import time

import numpy as np

from ahtbench.errors import UserError
from ahtbench.overcooked.engine import N_ACTIONS
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import observation_shape
from ahtbench.rollout import InvalidActionError, validate_actions
from ahtbench.sandbox import caps
from ahtbench.sandbox.base import SandboxBase
from ahtbench.sandbox.declared import check_declared_files
from ahtbench.sandbox.inputs import shared_recorder
from ahtbench.sandbox.limits import DEFAULT_LIMITS, Limits
from ahtbench.submission import Submission, SubmissionError, load_factory


class InProcessSandbox(SandboxBase):
    """A `Sandbox` without a process: what `Sandbox(submission, Limits(isolation="none"))` gives."""

    def __init__(self, submission: Submission, limits: Limits = DEFAULT_LIMITS) -> None:
        self.submission = submission
        self.limits = limits
        self.isolation, self.warning = "none", None
        check_declared_files(submission, limits.allowed_paths)  # the same rule at every level
        self.process_cap = None
        self.unenforced = caps.unenforced("none", None)
        self.time_used = 0.0
        self.inputs: set[str] = set()
        self._agents: dict[str, object] = {}
        self._factory = None
        self._agent = None
        self._obs: np.ndarray | None = None
        self._actions: np.ndarray | None = None
        self._closed = False

    def _call(self, phase: str, function, *args):
        if self._closed:
            raise SubmissionError(f"{self.submission.describe()}: the sandbox is closed")
        loading = phase.startswith(("import", "make_agent"))
        recorder = shared_recorder()
        recorder.paths.clear()
        recorder.keep = (str(self.submission.path.parent), *map(str, self.submission.files))
        recorder.active = loading
        start = time.perf_counter()
        try:
            return function(*args)
        except InvalidActionError as err:
            raise SubmissionError(f"{self.submission.describe()}: {err}") from None
        except UserError:
            raise
        except BaseException as err:  # noqa: BLE001 -- everything the submission does is reported
            if isinstance(err, KeyboardInterrupt):
                raise
            raise SubmissionError(
                f"{self.submission.describe()}: {phase} raised {type(err).__name__}: {err}"
            ) from None
        finally:
            self.time_used += time.perf_counter() - start
            recorder.active = False
            if loading:
                self.inputs.update(recorder.user_files())

    def load(self, layout: str) -> None:
        if layout in self._agents:
            return
        if self._factory is None:
            self._factory = self._call("import", load_factory, self.submission)
        self._agents[layout] = self._call(f"make_agent({layout!r})", self._factory, layout)

    def reset(self, layout: str, n_games: int, seed: int) -> None:
        from ahtbench.sandbox.child import _seed_globals

        self.load(layout)
        self._agent = self._agents[layout]
        self._n_games = n_games
        self._obs = np.empty((n_games, *observation_shape(get_layout(layout))), np.uint8)
        _seed_globals(seed)
        self._call("reset()", self._agent.reset, n_games, int(seed))

    def obs_buffer(self) -> np.ndarray:
        if self._obs is None:
            raise RuntimeError("obs_buffer() before reset()")
        return self._obs

    def send_act(self, *parts: np.ndarray) -> None:
        if not parts:
            obs = self._obs
        else:
            obs = parts[0] if len(parts) == 1 else np.concatenate(parts)
        result = self._call("act()", self._agent.act, obs)
        self._actions = self._call("act()", validate_actions, result, self._n_games, "act()")

    def receive_act(self) -> np.ndarray:
        actions = np.asarray(self._actions, np.int64)
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise SubmissionError(f"{self.submission.describe()}: returned invalid actions")
        return actions

    def close(self) -> None:
        self._closed = True
        self._agents.clear()
