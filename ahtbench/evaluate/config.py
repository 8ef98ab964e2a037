"""What `ahtbench evaluate` does: its defaults and its options."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from ahtbench.sandbox import Limits
from ahtbench.sandbox.limits import (
    ALLOW_PATH_HELP,
    DISK_LIMIT_HELP,
    MEMORY_LIMIT_HELP,
    PROC_LIMIT_HELP,
)
from ahtbench.stats import CI_METHODS, CI_PARTNERS
from ahtbench.submission import AGENT_SEED_HELP
from ahtbench.train.entries import BUDGETS

# returns of one (partner, layout, seat) have a median standard deviation of 28 points with the
# bundled behaviour-cloned MLP (9 with the scripted chef), so the 95% CI of a typical (median)
# partner's mean over its 200 episodes is +-4.0 points (+-1.2 with the chef); 50 per seat would
# give +-5.7.
DEFAULT_EPISODES = 100
DEFAULT_SEED = 0
DEFAULT_DB = "results/ahtbench.sqlite"
DEFAULT_PARTNERS_MODULE = "ahtbench.partners"
HELD_OUT = "held-out"
BOOTSTRAP_REPS = 2000
STATS_SEED = 0


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def default_workers(n_tasks: int, sandboxed: bool = False) -> int:
    """Worker processes for `n_tasks` layout batches, at most one per batch: one per core, or
    one per two cores where each plays a submission that computes in a process of its own
    (`sandboxed`): the worker's partners and that process keep two cores busy between them,
    and every further pair of processes costs a start-up (with torch, seconds of CPU each)."""
    return max(1, min(available_cores() // (2 if sandboxed else 1), n_tasks))


@dataclass(frozen=True)
class EvalConfig:
    """What `ahtbench evaluate` does; the command line is generated from these fields."""

    path: str = field(
        metadata={"help": "agent .py file, checkpoint .pt or ONNX model .onnx to evaluate"}
    )
    layouts: tuple[str, ...] | None = field(
        default=None,
        metadata={
            "help": "layouts to evaluate on (default: all five, or the layouts a checkpoint or "
            "ONNX model plays), or one grid file of your own kitchen, with a held-out set built "
            "for it (docs/kitchens.md)"
        },
    )
    partners: str = field(
        default="*",
        metadata={
            "metavar": "GLOB",
            "help": "only held-out partners whose id matches this glob, e.g. 'chef-slowed-*'",
        },
    )
    episodes: int = field(
        default=DEFAULT_EPISODES,
        metadata={
            "metavar": "N",
            "help": f"episodes per partner, layout and seat (default: {DEFAULT_EPISODES})",
        },
    )
    seed: int = field(
        default=DEFAULT_SEED,
        metadata={
            "metavar": "S",
            "help": "evaluation seed; every run's seed is derived from it and recorded",
        },
    )
    agent_seed: int | None = field(
        default=None,
        metadata={"metavar": "K", "help": AGENT_SEED_HELP},
    )
    name: str | None = field(
        default=None,
        metadata={
            "metavar": "NAME",
            "help": "name to store the results under (default: the file name without extension, "
            "and ' seed K' with --agent-seed K)",
        },
    )
    workers: int | None = field(
        default=None,
        metadata={
            "metavar": "N",
            "help": "processes playing layouts in parallel, each with its own submission process "
            "(default: one per two cores, as each keeps two busy with its submission process; "
            "one per core with --isolation none or for reference runs; at most one per layout "
            "to play)",
        },
    )
    backend: str = field(
        default="local",
        metadata={
            "metavar": "NAME",
            "help": "where layouts are played: local processes, or ray (a Ray cluster; needs the "
            "ray extra: pip install 'ahtbench[ray]') (default: local)",
        },
    )
    address: str | None = field(
        default=None,
        metadata={
            "metavar": "ADDR",
            "help": "with --backend ray: the cluster's address, e.g. 10.0.0.1:6379 (default: "
            "RAY_ADDRESS, else a Ray instance with --workers CPUs started for this command)",
        },
    )
    db: str = field(default=DEFAULT_DB, metadata={"metavar": "PATH", "help": "SQLite results file"})
    ci: str = field(
        default=CI_PARTNERS,
        metadata={
            "choices": CI_METHODS,
            "help": "what the 95%% CIs of the scores resample: partners (within each layout "
            "and category, then their episodes) or episodes only (the partners stay)",
        },
    )
    json: str | None = field(
        default=None, metadata={"metavar": "PATH", "help": "also write a JSON summary here"}
    )
    registry: str = field(
        default=DEFAULT_PARTNERS_MODULE,
        metadata={"metavar": "MODULE", "help": "Python module of the partner registry"},
    )
    partner_budget: str = field(
        default="full",
        metadata={
            "choices": tuple(BUDGETS),
            "help": "on a custom kitchen (a grid file): the training budget of its two held-out "
            "self-play partners, trained once and cached (default: full, minutes on 2 cores; "
            "smoke for tests and trials)",
        },
    )
    no_train: bool = field(
        default=False,
        metadata={
            "help": "on a custom kitchen: leave out its self-play partners instead of training them"
        },
    )
    reference: bool = field(
        default=False,
        metadata={
            "help": "store this submission as a reference entry: its returns set normalizers"
        },
    )
    load_timeout: float = field(
        default=Limits.load_s,
        metadata={
            "metavar": "S",
            "help": "seconds the submission may take to import and make its agent for a layout",
        },
    )
    call_timeout: float = field(
        default=Limits.call_s,
        metadata={"metavar": "S", "help": "seconds one reset() or act() call may take"},
    )
    time_budget: float = field(
        default=Limits.total_s,
        metadata={
            "metavar": "S",
            "help": "seconds all of the submission's calls may take together",
        },
    )
    memory_limit: int = field(
        default=Limits.memory_mb, metadata={"metavar": "MIB", "help": MEMORY_LIMIT_HELP}
    )
    disk_limit: int = field(
        default=Limits.disk_mb, metadata={"metavar": "MIB", "help": DISK_LIMIT_HELP}
    )
    proc_limit: int = field(
        default=Limits.max_processes, metadata={"metavar": "N", "help": PROC_LIMIT_HELP}
    )
    allow_path: tuple[str, ...] = field(
        default=Limits.allowed_paths, metadata={"metavar": "DIR", "help": ALLOW_PATH_HELP}
    )
    isolation: str = field(
        default=Limits.isolation,
        metadata={
            "metavar": "LEVEL",
            "help": "how the submission runs: bwrap (bubblewrap: read-only files, no network), "
            "process (its own process, your rights), none (inside the evaluator, for debugging); "
            "default auto: bwrap where it works, else process with a warning",
        },
    )

    @property
    def limits(self) -> Limits:
        return Limits(
            load_s=self.load_timeout,
            call_s=self.call_timeout,
            total_s=self.time_budget,
            memory_mb=self.memory_limit,
            disk_mb=self.disk_limit,
            max_processes=self.proc_limit,
            isolation=self.isolation,
            allowed_paths=tuple(self.allow_path),
        )
