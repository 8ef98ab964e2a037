"""What a submission may use: time, memory, disk, processes, output, and how much of the machine
it sees."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ahtbench.errors import UserError

# bwrap, its init and the sandbox's own process count too, and Python starts a thread or two
MIN_PROCESSES = 8
# the sandbox's own Python with numpy maps about this much before the submission's first line
MIN_MEMORY_MB = 64

# One wording for the options that every command running a submission offers (evaluate, play,
# serve); `ahtbench.commands.options.add_sandbox_options` and `EvalConfig` both use it.
MEMORY_LIMIT_HELP = "MiB of address space the submission process may use (RLIMIT_AS)"
DISK_LIMIT_HELP = (
    "MiB that the submission's private /tmp, $HOME and working directory hold together "
    "(a size-limited tmpfs under bwrap; at the process level only each file's size is capped)"
)
PROC_LIMIT_HELP = (
    "processes and threads the submission may have at once, enforced by the kernel (a cgroup's "
    "pids.max where writable, else RLIMIT_NPROC in bwrap's user namespace)"
)
ALLOW_PATH_HELP = (
    "folders outside the agent file's own in which its AHTBENCH_FILES may declare files "
    "(by default a submission may declare only files inside its own folder)"
)


@dataclass(frozen=True)
class Limits:
    """What a submission may use; breaking a limit ends its evaluation.

    Attributes:
        load_s: seconds to import the submission and make its agent for one layout.
        call_s: seconds for one reset() or act() call.
        total_s: seconds for all calls of one sandbox process together (loads included).
        memory_mb: address-space limit (RLIMIT_AS) of the submission process, in MiB.
        disk_mb: MiB its private /tmp, $HOME and working directory hold together (under bwrap
            one size-limited tmpfs); no file it writes may grow past it (RLIMIT_FSIZE).
        max_processes: processes and threads it may have at once (`ahtbench.sandbox.caps`).
        output_bytes: bytes the submission may print to stdout and stderr together.
        isolation: "bwrap", "process", "none", or "auto" (bwrap where it works, else process);
            see `ahtbench.sandbox.isolation`.
        allowed_paths: folders besides the agent file's own where its declared files
            (AHTBENCH_FILES) may lie (`ahtbench.sandbox.declared`).
    """

    load_s: float = 120.0
    call_s: float = 30.0
    total_s: float = 3600.0
    memory_mb: int = 4096
    disk_mb: int = 512
    max_processes: int = 64
    output_bytes: int = 1 << 20
    isolation: str = "auto"
    allowed_paths: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for option, seconds in (
            ("--load-timeout", self.load_s),
            ("--call-timeout", self.call_s),
            ("--time-budget", self.total_s),
        ):
            if not 0 < seconds < math.inf:  # also refuses nan
                raise UserError(f"{option} must be a positive number of seconds, got {seconds}")
        if self.memory_mb < MIN_MEMORY_MB:
            raise UserError(
                f"--memory-limit must be at least {MIN_MEMORY_MB} MiB (the sandbox's own Python "
                f"needs it), got {self.memory_mb}"
            )
        if self.disk_mb < 1:
            raise UserError(f"--disk-limit must be at least 1 MiB, got {self.disk_mb}")
        if self.max_processes < MIN_PROCESSES:
            raise UserError(
                f"--proc-limit must be at least {MIN_PROCESSES} (the sandbox's own processes "
                f"count too), got {self.max_processes}"
            )


DEFAULT_LIMITS = Limits()
