"""What a study with people found: each agent's return with people, and agent-vs-agent
differences paired within participants (`ahtbench leaderboard --human`).

The unit is the participant: an agent's value for a participant is the mean return of that
participant's complete 400-step games with it (over the study's layouts, which the
counterbalanced order gives everyone alike). An agent's row is the mean over participants with
a 95% bootstrap CI resampling participants; a pair's row is the mean over participants who
played both of (A - B), with a paired bootstrap CI (`stats.paired_difference`), so differences
between people cancel out of the comparison.
"""

from __future__ import annotations

import contextlib
import itertools
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahtbench import stats
from ahtbench.errors import UserError
from ahtbench.evaluate import BOOTSTRAP_REPS, STATS_SEED
from ahtbench.overcooked.engine import HORIZON


@dataclass(frozen=True)
class AgentWithPeople:
    """One agent's games with people in a study."""

    name: str
    games: int
    participants: int
    mean: float
    ci: tuple[float, float]


@dataclass(frozen=True)
class StudyReport:
    """Per agent, and per pair of agents (A before B in the order first played)."""

    study: str
    participants: int
    games: int
    agents: tuple[AgentWithPeople, ...]
    pairs: tuple[tuple[str, str, stats.PairedDifference], ...]


def _games(paths: Sequence[str | Path], study: str | None, include_short: bool) -> list[tuple]:
    rows = []
    for i, path in enumerate(Path(p) for p in paths):
        if not path.is_file():
            raise UserError(f"results file {path} does not exist; pass the --db that serve used")
        with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as db:
            if not db.execute(
                "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'human_games'"
            ).fetchone():
                continue
            query = (
                "SELECT study, participant, agent_name, return FROM human_games "
                "WHERE status = 'complete'"
            )
            params: list = []
            if study is not None:
                query += " AND study = ?"
                params.append(study)
            if not include_short:
                query += " AND steps = ?"
                params.append(HORIZON)
            rows += [
                (s, f"{i}:{p}", a, r) for s, p, a, r in db.execute(query + " ORDER BY id", params)
            ]
    return rows


def study_report(
    paths: Sequence[str | Path],
    study: str | None = None,
    include_short: bool = False,
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
) -> StudyReport:
    """The report of one study (None: every study's games pooled) over results files.

    Raises:
        UserError: no complete games with people in the files.
    """
    rows = _games(paths, study, include_short)
    if not rows:
        where = f" of study {study}" if study else ""
        short = "" if include_short else " (games shorter than 400 steps are left out)"
        raise UserError(
            f"no complete games with people{where} in {', '.join(map(str, paths))}{short}"
        )
    agents = list(dict.fromkeys(a for _, _, a, _ in rows))
    people = list(dict.fromkeys(p for _, p, _, _ in rows))
    # (participants, agents) mean return; NaN where a participant never played the agent
    means = np.full((len(people), len(agents)), np.nan)
    for j, agent in enumerate(agents):
        for i, person in enumerate(people):
            mine = [r for _, p, a, r in rows if p == person and a == agent]
            if mine:
                means[i, j] = np.mean(mine)
    results = []
    for j, agent in enumerate(agents):
        values = means[:, j][np.isfinite(means[:, j])]
        boot = stats.bootstrap_ragged_means([values], reps, random_state)[:, 0]
        low, high = stats.percentile_ci(boot)
        results.append(
            AgentWithPeople(
                agent,
                sum(a == agent for _, _, a, _ in rows),
                len(values),
                float(values.mean()),
                (float(low), float(high)),
            )
        )
    pairs = tuple(
        (
            agents[a],
            agents[b],
            stats.paired_difference(means[:, a], means[:, b], reps, random_state),
        )
        for a, b in itertools.combinations(range(len(agents)), 2)
    )
    return StudyReport(study or "all studies", len(people), len(rows), tuple(results), pairs)


def study_view(report: StudyReport):
    """The report as a leaderboard `View` (so every leaderboard format renders it)."""
    from ahtbench.leaderboard.views import Cell, View

    def f(x: float) -> str:
        return "-" if not np.isfinite(x) else f"{x:.1f}"

    rows = [
        (
            Cell(a.name, a.name),
            Cell("", ""),
            Cell(f"{f(a.mean)} [{f(a.ci[0])}, {f(a.ci[1])}]", a.mean),
            Cell(str(a.participants), a.participants),
            Cell(str(a.games), a.games),
        )
        for a in report.agents
    ]
    rows += [
        (
            Cell(f"{a} - {b}", f"{a} - {b}"),
            Cell("paired", "paired"),
            Cell(f"{f(d.diff)} [{f(d.diff_ci[0])}, {f(d.diff_ci[1])}]", d.diff),
            Cell(str(d.n), d.n),
            Cell("", ""),
        )
        for a, b, d in report.pairs
    ]
    notes = (
        f"Study {report.study}: {report.participants} participants, {report.games} complete "
        "games. Return: mean over participants of each participant's mean return with the "
        "agent, 95% bootstrap CI resampling participants. A - B: mean over the participants who "
        "played both of their difference, with a paired bootstrap CI (the same participants in "
        "every resample).",
    )
    headers = ("agent", "", "return with people [95% CI]", "participants", "games")
    numeric = (False, False, True, True, True)
    return View("human", "Games with people", headers, numeric, tuple(rows), notes)


def study_csv(report: StudyReport) -> str:
    """One row per agent and per pair, full precision."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["row", "a", "b", "mean", "ci_low", "ci_high", "participants", "games"])
    for a in report.agents:
        w.writerow(["agent", a.name, "", a.mean, *a.ci, a.participants, a.games])
    for a, b, d in report.pairs:
        w.writerow(["paired", a, b, d.diff, *d.diff_ci, d.n, ""])
    return buf.getvalue()
