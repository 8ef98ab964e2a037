"""Reading a results file's episodes straight from SQL, beside the code under test (tests only).

A run's episodes are one packed row of `run_episodes` (`ahtbench.store.records.pack_episodes`);
`episode_rows` expands them back into one row per episode, so that a test can check a table
against the file without going through `Store.episodes`.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from ahtbench.store.records import unpack_episodes


def episode_rows(db: Path | sqlite3.Connection, query: str, *params) -> list[tuple]:
    """The rows of `query`, whose last column is ``e.data`` (of ``run_episodes e``), one per
    episode: its other columns, then (episode, return, shaped, partner_shaped). A row whose
    data is NULL (a LEFT JOIN to a run without episodes) stays one row, ending in Nones."""
    con = db if isinstance(db, sqlite3.Connection) else sqlite3.connect(db)
    try:
        rows = con.execute(query, params).fetchall()
    finally:
        if con is not db:
            con.close()
    out = []
    for *head, data in rows:
        if data is None:
            out.append((*head, None, None, None, None))
            continue
        values = unpack_episodes(data)
        out += [(*head, i, *map(float, values[:, i])) for i in range(values.shape[1])]
    return out


def mean_returns(db: Path, query: str, *params) -> dict:
    """{key columns: mean return} over `episode_rows(db, query, *params)`."""
    sums: dict = {}
    for *key, _, ret, _, _ in episode_rows(db, query, *params):
        key = key[0] if len(key) == 1 else tuple(key)
        total, n = sums.get(key, (0.0, 0))
        sums[key] = (total + ret, n + 1)
    return {key: total / n for key, (total, n) in sums.items()}
