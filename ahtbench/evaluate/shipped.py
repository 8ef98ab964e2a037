"""Reference runs shipped with ahtbench: copied from the bundled leaderboard/results.sqlite into a
results file that lacks them, so that a fresh user's first evaluation computes none.

A shipped run is used only where it is exactly the run the evaluation would compute: the same
reference name and code fingerprint, ahtbench version, partner set version, partner, layout,
seat, seed and episodes. Anything else (an older bundled file, changed chef code, a custom
registry) is computed as before.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from pathlib import Path

from ahtbench.evaluate.pairs import Pair
from ahtbench.evaluate.references import Reference, _reference_record
from ahtbench.store import RunKey, RunResult, Store
from ahtbench.store.records import unpack_episodes

BUNDLED_RESULTS = Path(__file__).resolve().parents[2] / "leaderboard" / "results.sqlite"

_RUNS = (
    "SELECT r.id, r.partner_id, r.layout, r.seat, r.started, r.wall_s, r.submission_s "
    "FROM runs r JOIN submissions s ON r.submission_id = s.id "
    "WHERE s.name = ? AND s.fingerprint = ? AND s.ahtbench_version = ? "
    "AND s.partner_set_version = ? AND s.is_reference = 1 AND r.status = 'done' "
    "AND r.seed = ? AND r.episodes = ? AND r.layout = ?"
)
_EPISODES = "SELECT data FROM run_episodes WHERE run_id = ?"


def import_shipped(
    store: Store,
    reference: Reference,
    partner_set_version: str,
    missing: Sequence[Pair],
    source: Path | None = None,
) -> list[Pair]:
    """Copy the shipped runs of `reference` for the `missing` pairs into `store`.

    Args:
        store: the user's results file.
        reference: a built-in reference entry.
        partner_set_version: the registry's version (shipped runs of another are not used).
        missing: pairs (all of one seed and episodes per layout) the store has no result for.
        source: the bundled results file (default: `BUNDLED_RESULTS`).

    Returns:
        The pairs still missing: those the bundled file has no matching runs (both seats) for.
    """
    source = BUNDLED_RESULTS if source is None else Path(source)
    if not missing or not source.is_file() or _same_file(source, store.path):
        return list(missing)
    record = _reference_record(reference, partner_set_version)
    found: list[tuple[Pair, list[tuple[RunKey, RunResult]]]] = []
    try:
        # immutable: read the committed file as it is, never writing beside it (no -wal, -shm)
        con = sqlite3.connect(f"file:{source}?immutable=1", uri=True)
    except sqlite3.Error:
        return list(missing)
    try:
        by_layout: dict[tuple[str, int, int], list[Pair]] = {}
        for pair in missing:
            by_layout.setdefault((pair.layout, pair.seed, pair.episodes), []).append(pair)
        for (layout, seed, episodes), pairs in by_layout.items():
            rows = con.execute(
                _RUNS,
                (
                    record.name,
                    record.fingerprint,
                    record.ahtbench_version,
                    record.partner_set_version,
                    seed,
                    episodes,
                    layout,
                ),
            ).fetchall()
            runs = {(row[1], row[3]): row for row in rows}  # (partner id, seat) -> run
            for pair in pairs:
                seats = [runs.get((pair.partner_id, seat)) for seat in (0, 1)]
                if None in seats:
                    continue
                results = [_result(con, row, episodes) for row in seats]
                if None not in results:
                    found.append((pair, list(zip(pair.runs(), results, strict=True))))
    except sqlite3.Error:  # an older or damaged bundled file: compute instead
        return list(missing)
    finally:
        con.close()
    if found:
        store.record_runs(store.submission_id(record), [run for _, runs in found for run in runs])
    copied = {pair for pair, _ in found}
    return [pair for pair in missing if pair not in copied]


def _result(con: sqlite3.Connection, row: tuple, episodes: int) -> RunResult | None:
    run_id, _, _, _, started, wall_s, submission_s = row
    packed = con.execute(_EPISODES, (run_id,)).fetchone()
    if packed is None:
        return None
    values = unpack_episodes(packed[0])
    if values.shape[1] != episodes:
        return None
    return RunResult(*values.copy(), started, wall_s, submission_s)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve().samefile(Path(b).resolve())
    except OSError:
        return False
