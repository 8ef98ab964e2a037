"""The agents a study offers, and the seat that asks one for an action once per tick.

An agent is named on the command line as

* an agent ``.py`` file, a checkpoint ``.pt`` or an ONNX model ``.onnx``: run in the
  evaluator's sandbox (`ahtbench.sandbox.Sandbox`) with the evaluator's limits, exactly as
  ``evaluate`` runs it;
* a reference entry's key (``sp``, ``br8``, ...): its file in ``agents/reference/``, likewise
  sandboxed, stored under the entry's label as the bundled leaderboard names it;
* ``reference:chef`` (or ``chef``), ``random`` or ``idle``: ahtbench's own code, played
  in-process as ``evaluate`` plays its built-in reference.

``NAME=SPEC`` stores the agent's games under NAME. The stored identity (sha256 of the file and of
every file it loaded) is the one ``evaluate`` records, so a person's games land on the same
leaderboard row as the agent's evaluation.
"""

from __future__ import annotations

import concurrent.futures
import importlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahtbench import __version__
from ahtbench.errors import UserError
from ahtbench.hashing import sha256_file
from ahtbench.overcooked.engine import Action
from ahtbench.rollout import validate_actions
from ahtbench.sandbox import Limits, Sandbox
from ahtbench.store import SubmissionRecord
from ahtbench.submission import Submission, SubmissionError, inspect_submission, one_line

REFERENCE_DIR = Path(__file__).resolve().parents[2] / "agents" / "reference"
# Trusted built-ins, played in-process: name -> "module:factory" of a callable layout -> Agent.
BUILTINS = {
    "reference:chef": "ahtbench.scripted:ScriptedChef",
    "random": "ahtbench.agent:RandomAgent",
    "idle": "ahtbench.agent:IdleAgent",
}
ALIASES = {"chef": "reference:chef"}


@dataclass(frozen=True)
class AgentSpec:
    """One agent a study offers.

    Attributes:
        name: the name its games are stored under.
        record: its identity in the results store.
        submission: the sandboxed file, or None for a built-in.
        factory: "module:attr" of a built-in, or None.
    """

    name: str
    record: SubmissionRecord
    submission: Submission | None = None
    factory: str | None = None

    @property
    def sha256(self) -> str:
        return self.record.sha256

    def plays(self, layout: str) -> bool:
        sub = self.submission
        return sub is None or not sub.layouts or layout in sub.layouts


def resolve_agent(
    text: str,
    partner_set_version: str,
    limits: Limits | None = None,
    agent_seed: int | None = None,
) -> AgentSpec:
    """Turn one ``--agents`` item into an `AgentSpec`; a sandboxed agent is loaded once here.
    An agent .py file (a reference entry's too) is made with ``seed=agent_seed`` unless None.

    Loading every layout it plays, as ``evaluate`` does, records the files it opens (its
    checkpoints) in its identity and makes a broken agent fail at start-up, not in a game.

    Raises:
        UserError: an unknown name, a path that is not a submission, or an agent that fails to load.
    """
    name, sep, spec = text.partition("=")
    if not sep:
        name, spec = "", text
    spec = ALIASES.get(spec.strip(), spec.strip())
    if spec in BUILTINS:
        module = importlib.import_module(BUILTINS[spec].partition(":")[0])
        record = SubmissionRecord(
            name=name or spec,
            kind="reference",
            path=BUILTINS[spec],
            sha256=sha256_file(Path(module.__file__)),
            inputs={},
            ahtbench_version=__version__,
            partner_set_version=partner_set_version,
            is_reference=spec.startswith("reference:"),
        )
        return AgentSpec(record.name, record, factory=BUILTINS[spec])
    path = Path(spec)
    if not path.exists() and (REFERENCE_DIR / f"{spec}.py").is_file():
        from ahtbench.train.entries import ENTRIES

        path = REFERENCE_DIR / f"{spec}.py"
        if spec in ENTRIES and not name:
            name = ENTRIES[spec].seed_label(agent_seed or 0)
        name = name or spec
    elif not path.exists() and "/" not in spec and not path.suffix:
        raise UserError(
            f"unknown agent {spec!r}: pass an agent .py file, a checkpoint .pt, an ONNX model "
            ".onnx, a reference entry "
            f"({', '.join(sorted(p.stem for p in REFERENCE_DIR.glob('*.py')))}) or one of "
            f"{', '.join(BUILTINS)}"
        )
    submission = inspect_submission(path, agent_seed if path.suffix == ".py" else None)
    from ahtbench.overcooked.layouts import LAYOUTS

    with Sandbox(submission, limits or Limits()) as sandbox:
        for layout in submission.layouts or tuple(LAYOUTS):
            sandbox.load(layout)
        inputs = {p: sha256_file(p) for p in sorted(sandbox.inputs) if Path(p).is_file()}
    inputs.pop(str(submission.path), None)
    record = SubmissionRecord(
        name=name or submission.default_name,
        kind=submission.kind,
        path=str(submission.path),
        sha256=submission.sha256,
        inputs=inputs,
        agent_seed=submission.agent_seed,
        ahtbench_version=__version__,
        partner_set_version=partner_set_version,
    )
    return AgentSpec(record.name, record, submission=submission)


class AgentSeat:
    """The agent's seat in one game: asked for an action once per tick, never waited for.

    All calls into the agent (start, reset, act, close) run on one thread of their own, in
    order, so a sandbox is only ever used from one thread. `ask` hands the agent an observation;
    `take` collects its answer at the next tick if it is there, and is "stay" (missed) if not.
    An agent slower than the tick is asked again only once it has answered, and its answer is
    played at the first tick after it arrives (its lag is recorded), as a slow person's would
    be. An agent that raised or broke a sandbox limit stays for the rest of the game, and
    `error` says why.
    """

    def __init__(
        self, spec: AgentSpec, layout: str, seed: int, limits: Limits | None = None
    ) -> None:
        self.spec = spec
        self.layout = layout
        self.seed = int(seed)
        self.limits = limits or Limits()
        self.error: str | None = None
        self._agent = None
        self._sandbox: Sandbox | None = None
        self._pending: concurrent.futures.Future | None = None
        self._asked_at = -1
        self._thread = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="agent")

    def start(self) -> concurrent.futures.Future:
        """Start the agent and reset it for one game; the future holds any error."""
        return self._thread.submit(self._start)

    def _start(self) -> None:
        try:
            if self.spec.submission is not None:
                self._sandbox = Sandbox(self.spec.submission, self.limits)
                self._agent = self._sandbox.agent(self.layout)
            else:
                module, _, attr = self.spec.factory.partition(":")
                self._agent = getattr(importlib.import_module(module), attr)(self.layout)
            self._agent.reset(1, self.seed)
        except SubmissionError as err:
            self.error = str(err)
        except Exception as err:  # noqa: BLE001 -- a built-in that fails is reported the same way
            self.error = one_line(f"{self.spec.name}: {type(err).__name__}: {err}")

    def _act(self, obs: np.ndarray) -> int:
        return int(validate_actions(self._agent.act(obs), 1, self.spec.name)[0])

    def ask(self, obs: np.ndarray, step: int) -> None:
        """Hand the agent the (1, H, W, 26) observation of step `step` (unless it is busy)."""
        if self.error is None and self._agent is not None and self._pending is None:
            self._asked_at = step
            self._pending = self._thread.submit(self._act, obs)

    def take(self, step: int) -> tuple[int, bool, int]:
        """(action, missed, lag) for step `step`.

        The agent's answer if one is in: to the observation of step `step` (lag 0), or, from an
        agent slower than the tick, to the observation of `lag` steps before. None in: stay,
        missed.
        """
        pending = self._pending
        if pending is None or not pending.done():
            return int(Action.STAY), True, 0
        self._pending = None
        try:
            action = pending.result()
        except Exception as err:  # noqa: BLE001 -- SubmissionError, or a built-in's bad answer
            self.error = one_line(str(err))
            return int(Action.STAY), True, 0
        return action, False, step - self._asked_at

    def close(self) -> None:
        """Stop the agent once any call in flight returns (a hung call ends at its time limit)."""

        def stop() -> None:
            if self._sandbox is not None:
                self._sandbox.close()

        self._thread.submit(stop)
        self._thread.shutdown(wait=False)
