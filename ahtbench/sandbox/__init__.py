"""Runs a submission apart from the evaluator and plays it through a narrow, checked channel.

* `Sandbox` (`parent`): the evaluator's side; `Sandbox(submission, limits).agent(layout)` is an
  `Agent` that plays through the submission process.
* `child`: that process, ``python -m ahtbench.sandbox``.
* `channel`: the pipe messages and the shared memory between them.
* `Limits` (`limits`): time, memory, disk, processes, output, and the isolation level.
* `isolation`: the levels none < process < bwrap, and bubblewrap's command line.
* `caps`: the kernel's caps on processes (a pids cgroup, RLIMIT_NPROC) and writable space.
* `declared`: the rule that the files a submission declares lie inside its folder.
* `in_process`: the ``none`` level, the submission inside the evaluator (debugging only).

Threat model (docs/threat-model.md says the same): at ``process`` a submission is code you chose
to run, with your user's rights; the sandbox keeps results trustworthy against buggy or careless
submissions (crashes, hangs, memory blow-ups, bad actions, output floods), not against hostile
ones. At ``bwrap`` it also sees only a read-only view of Python, ahtbench and its own folder, has
no network, and cannot see the evaluator's processes or outlive it. At every level the files it
declares must lie inside its folder, and its processes and writable space are capped where the
level and the machine allow (docs/threat-model.md says which).
"""

from ahtbench.sandbox.base import SandboxAgent
from ahtbench.sandbox.limits import Limits
from ahtbench.sandbox.parent import STARTUP_S, Sandbox

__all__ = ["STARTUP_S", "Limits", "Sandbox", "SandboxAgent"]
