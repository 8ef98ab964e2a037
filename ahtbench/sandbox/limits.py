"""What a submission may use: time, memory, output, and how much of the machine it sees."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Limits:
    """What a submission may use; breaking a limit ends its evaluation.

    Attributes:
        load_s: seconds to import the submission and make its agent for one layout.
        call_s: seconds for one reset() or act() call.
        total_s: seconds for all calls of one sandbox process together (loads included).
        memory_mb: address-space limit (RLIMIT_AS) of the submission process, in MiB; under bwrap
            also the size of its private /tmp.
        output_bytes: bytes the submission may print to stdout and stderr together.
        isolation: "bwrap", "process", "none", or "auto" (bwrap where it works, else process);
            see `ahtbench.sandbox.isolation`.
    """

    load_s: float = 120.0
    call_s: float = 30.0
    total_s: float = 3600.0
    memory_mb: int = 4096
    output_bytes: int = 1 << 20
    isolation: str = "auto"


DEFAULT_LIMITS = Limits()
