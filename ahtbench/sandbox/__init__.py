"""Runs a submission apart from the evaluator and plays it through a narrow, checked channel.

* `Sandbox` (`parent`): the evaluator's side; `Sandbox(submission, limits).agent(layout)` is an
  `Agent` that plays through the submission process.
* `child`: that process, ``python -m ahtbench.sandbox``.
* `channel`: the pipe messages and the shared memory between them.
* `Limits` (`limits`): time, memory, output, and the isolation level.
* `isolation`: the levels none < process < bwrap, and bubblewrap's command line.
* `in_process`: the ``none`` level, the submission inside the evaluator (debugging only).

Threat model (the README's section says the same): at ``process`` a submission is code you chose
to run, with your user's rights; the sandbox keeps results trustworthy against buggy or careless
submissions (crashes, hangs, memory blow-ups, bad actions, output floods), not against hostile
ones. At ``bwrap`` it also sees only a read-only view of Python, ahtbench and its own folder, has
no network, and cannot see the evaluator's processes or outlive it.
"""

from ahtbench.sandbox.base import SandboxAgent
from ahtbench.sandbox.limits import Limits
from ahtbench.sandbox.parent import STARTUP_S, Sandbox

__all__ = ["STARTUP_S", "Limits", "Sandbox", "SandboxAgent"]
