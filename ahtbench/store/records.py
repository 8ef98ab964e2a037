"""The rows of a results file as Python values: who was evaluated, which run, what it returned."""

from __future__ import annotations

import hashlib
import json
import zlib
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np


@dataclass(frozen=True)
class SubmissionRecord:
    """What identifies a submission's results: same fields, same row, so reruns resume."""

    name: str
    kind: str
    path: str
    sha256: str
    inputs: dict[str, str]
    ahtbench_version: str
    partner_set_version: str
    is_reference: bool = False
    agent_seed: int | None = None  # make_agent(layout, seed=agent_seed); None: make_agent(layout)

    @property
    def fingerprint(self) -> str:
        identity = [self.sha256, sorted(self.inputs.items())]
        if self.agent_seed is not None:  # so that a file's seeds are submissions of their own
            identity.append({"agent_seed": self.agent_seed})
        return hashlib.sha256(json.dumps(identity).encode()).hexdigest()


@dataclass(frozen=True)
class RunKey:
    """One batch of episodes: the unit that is stored, skipped and resumed."""

    partner_id: str
    category: str
    layout: str
    seat: int
    seed: int
    episodes: int


@dataclass(frozen=True)
class RunResult:
    """The per-episode results of one run.

    Attributes:
        returns: (episodes,) float64 sparse team return.
        shaped: (episodes,) float64 shaped return of the submission's seat.
        partner_shaped: (episodes,) float64 shaped return of the partner's seat.
        started: ISO 8601 UTC start time.
        wall_s: seconds the run took.
        submission_s: seconds spent inside the submission's calls.
    """

    returns: np.ndarray
    shaped: np.ndarray
    partner_shaped: np.ndarray
    started: str
    wall_s: float
    submission_s: float


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


EPISODE_COLUMNS = ("return", "shaped", "partner_shaped")
"""What a run stores per episode, in `pack_episodes` order (soups are return / 20)."""


def pack_episodes(returns, shaped, partner_shaped) -> bytes:
    """One run's episodes as one value: its `EPISODE_COLUMNS` as little-endian float64 rows,
    zlib-compressed. Lossless, and about a seventh of the bytes of a table row per episode
    (returns and shaped rewards are small whole numbers), which keeps the bundled results file
    small as the board grows."""
    rows = np.stack([np.asarray(a, np.float64) for a in (returns, shaped, partner_shaped)])
    return zlib.compress(rows.astype("<f8").tobytes(), 9)


def unpack_episodes(data: bytes) -> np.ndarray:
    """`pack_episodes`'s rows again: (3, episodes) float64."""
    return np.frombuffer(zlib.decompress(data), "<f8").reshape(len(EPISODE_COLUMNS), -1)
