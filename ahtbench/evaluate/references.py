"""Reference entries: trusted agents whose returns set the normalizers, and their stored runs."""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahtbench import __version__
from ahtbench.hashing import sha256_file
from ahtbench.store import Store, SubmissionRecord


@dataclass(frozen=True)
class Reference:
    """A reference entry: trusted code played in-process, whose returns set the normalizers.

    Attributes:
        name: its name in the results store.
        factory: "module:attr" of a callable layout -> Agent.
    """

    name: str
    factory: str

    def make(self, layout: str):
        module, _, attr = self.factory.partition(":")
        return getattr(importlib.import_module(module), attr)(layout)


# The built-in reference, evaluated with the default episodes and seed for every partner that
# has no reference result in the results file yet.
REFERENCES = (Reference("reference:chef", "ahtbench.scripted:ScriptedChef"),)


def _reference_record(reference: Reference, partner_set_version: str) -> SubmissionRecord:
    module = importlib.import_module(reference.factory.partition(":")[0])
    path = str(Path(module.__file__).resolve())
    return SubmissionRecord(
        name=reference.name,
        kind="reference",
        path=reference.factory,
        sha256=sha256_file(path),
        inputs={},
        ahtbench_version=__version__,
        partner_set_version=partner_set_version,
        is_reference=True,
    )


def _reference_returns(
    store: Store, partner_set_version: str, references: Sequence[Reference] = REFERENCES
) -> dict[tuple[str, str], float]:
    """(partner id, layout) -> best mean return of any reference entry (seats pooled).

    Reference entries are the built-in `references` as their code is now (results of an older
    version of their code are ignored) and any submission evaluated with ``--reference``.
    """
    current = {r.name: _reference_record(r, partner_set_version).fingerprint for r in references}
    rows = store.db.execute(
        "SELECT r.partner_id, r.layout, s.kind, s.name, s.fingerprint, AVG(e.return), "
        "COUNT(DISTINCT r.seat) FROM episodes e JOIN runs r ON e.run_id = r.id "
        "JOIN submissions s ON r.submission_id = s.id WHERE s.is_reference = 1 "
        "AND r.status = 'done' AND s.partner_set_version = ? AND s.ahtbench_version = ? "
        "GROUP BY r.partner_id, r.layout, r.submission_id",
        (partner_set_version, __version__),
    )
    best: dict[tuple[str, str], float] = {}
    for partner_id, layout, kind, name, fingerprint, mean, seats in rows:
        if seats < 2 or (kind == "reference" and current.get(name) != fingerprint):
            continue
        key = (partner_id, layout)
        best[key] = max(best.get(key, -np.inf), mean)
    return best
