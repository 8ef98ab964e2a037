"""The results store: one SQLite file (WAL) of submissions, their runs, and every episode's result.

A run is one (submission, partner, layout, seat, seed, episodes) batch. It is written in one
transaction when it finishes, so a crash (even kill -9) loses at most the runs in flight, and
rerunning the same evaluation skips the finished ones. Many processes may use one file at once
(see `Store`); work they share, the reference entries' pairs, is claimed so that it is computed
once (`claims`).

Modules: `schema` (versions, migrations), `records` (row types), `connection` (opening, busy
retries, one-line errors), `results` (`Store`), `claims`, `maintenance` (check, backup).
"""

from ahtbench.store.records import RunKey, RunResult, SubmissionRecord, now
from ahtbench.store.results import Store
from ahtbench.store.schema import MIGRATIONS, SCHEMA_VERSION, StoreError, migrate

__all__ = [
    "MIGRATIONS",
    "SCHEMA_VERSION",
    "RunKey",
    "RunResult",
    "Store",
    "StoreError",
    "SubmissionRecord",
    "migrate",
    "now",
]
