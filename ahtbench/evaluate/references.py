"""Reference entries: trusted agents whose returns set the normalizers, and their stored runs.

Two kinds: the floor (`FLOOR`, the always-stay agent), whose return with a partner is what the
partner achieves alone (`R_floor`), and every other reference (the scripted chef, submissions
evaluated with ``--reference``), whose best return with a partner is `R_ref`.
"""

from __future__ import annotations

import hashlib
import importlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahtbench import __version__
from ahtbench.hashing import sha256_file
from ahtbench.store import Store, SubmissionRecord
from ahtbench.store.records import unpack_episodes


@dataclass(frozen=True)
class Reference:
    """A reference entry: trusted code played in-process, whose returns set the normalizers.

    Attributes:
        name: its name in the results store.
        factory: "module:attr" of a callable layout -> Agent.
        floor: True for the floor reference (its returns are `R_floor`, never `R_ref`).
    """

    name: str
    factory: str
    floor: bool = False

    def make(self, layout: str):
        module, _, attr = self.factory.partition(":")
        return getattr(importlib.import_module(module), attr)(layout)


# The built-in references, evaluated with the default episodes and seed, once per results file:
# the chef for every partner that has no (non-floor) reference result yet, the floor for every
# partner without a floor result. Their names and run keys are what other results files and
# tools look for: keep them stable.
CHEF = Reference("reference:chef", "ahtbench.scripted:ScriptedChef")
FLOOR = Reference("reference:floor", "ahtbench.evaluate.floor:AlwaysStay", floor=True)
REFERENCES = (CHEF, FLOOR)
# R_ref and R_floor are rounded to this many decimals, so that SQL's average here and the
# leaderboard's mean of seat means (equal up to float rounding) give the same scores.
NORMALIZER_DIGITS = 9


def with_floor(references: Sequence[Reference]) -> tuple[Reference, ...]:
    """`references`, plus `FLOOR` when none of them is a floor: every evaluation has one."""
    references = tuple(references)
    return references if any(r.floor for r in references) else (*references, FLOOR)


def _code_sha256(module) -> str:
    """sha256 of a reference's code: its module's file, or every source file (.py, .c) of its
    package, so that a change anywhere in the chef's package counts as new reference code."""
    path = Path(module.__file__).resolve()
    if path.name != "__init__.py":
        return sha256_file(path)
    digest = hashlib.sha256()
    for source in sorted(path.parent.rglob("*")):
        if source.suffix in (".py", ".c") and source.is_file():
            digest.update(f"{source.relative_to(path.parent).as_posix()}\0".encode())
            digest.update(bytes.fromhex(sha256_file(source)))
    return digest.hexdigest()


def _reference_record(reference: Reference, partner_set_version: str) -> SubmissionRecord:
    module = importlib.import_module(reference.factory.partition(":")[0])
    return SubmissionRecord(
        name=reference.name,
        kind="reference",
        path=reference.factory,
        sha256=_code_sha256(module),
        inputs={},
        ahtbench_version=__version__,
        partner_set_version=partner_set_version,
        is_reference=True,
    )


def _reference_means(
    store: Store, partner_set_version: str, references: Sequence[Reference]
) -> list[tuple[str, str, str, float]]:
    """(name, partner id, layout, mean return with both seats pooled) of every current reference
    submission with both seats stored.

    Built-in references count as their code is now (results of an older version of their code
    are ignored); any submission evaluated with ``--reference`` counts as it is.
    """
    current = {r.name: _reference_record(r, partner_set_version).fingerprint for r in references}
    rows = store.db.execute(
        "SELECT r.partner_id, r.layout, r.submission_id, s.kind, s.name, s.fingerprint, "
        "r.seat, e.data FROM run_episodes e JOIN runs r ON e.run_id = r.id "
        "JOIN submissions s ON r.submission_id = s.id WHERE s.is_reference = 1 "
        "AND r.status = 'done' AND s.partner_set_version = ? AND s.ahtbench_version = ?",
        (partner_set_version, __version__),
    )
    groups: dict[tuple, tuple[set[int], list[np.ndarray]]] = {}
    for partner_id, layout, submission_id, kind, name, fingerprint, seat, data in rows:
        if kind == "reference" and current.get(name) != fingerprint:
            continue
        seats, returns = groups.setdefault((name, partner_id, layout, submission_id), (set(), []))
        seats.add(seat)
        returns.append(unpack_episodes(data)[0])
    means = []
    for (name, partner_id, layout, _), (seats, returns) in groups.items():
        if len(seats) == 2:
            pooled = np.concatenate(returns)
            mean = math.fsum(pooled) / len(pooled)
            means.append((name, partner_id, layout, round(mean, NORMALIZER_DIGITS)))
    return means


def _reference_returns(
    store: Store, partner_set_version: str, references: Sequence[Reference] = REFERENCES
) -> dict[tuple[str, str], float]:
    """(partner id, layout) -> `R_ref`: the best mean return (seats pooled) of any reference
    entry except the floor: the built-in `references` and any submission evaluated with
    ``--reference``."""
    references = with_floor(references)
    floors = {r.name for r in references if r.floor}
    best: dict[tuple[str, str], float] = {}
    for name, partner_id, layout, mean in _reference_means(store, partner_set_version, references):
        if name not in floors:
            best[(partner_id, layout)] = max(best.get((partner_id, layout), -np.inf), mean)
    return best


def floor_returns(
    store: Store, partner_set_version: str, references: Sequence[Reference] = REFERENCES
) -> dict[tuple[str, str], float]:
    """(partner id, layout) -> `R_floor`: the mean return (seats pooled) of the partner with the
    floor reference, i.e. what it achieves alone."""
    references = with_floor(references)
    floors = {r.name for r in references if r.floor}
    return {
        (partner_id, layout): mean
        for name, partner_id, layout, mean in _reference_means(
            store, partner_set_version, references
        )
        if name in floors
    }
