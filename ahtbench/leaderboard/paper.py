"""The paper-style table (return with the proxy human and training cost) and the learning curves
of the reference entries, from their manifests."""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ahtbench import stats
from ahtbench.leaderboard.ranking import Provenance, _provenance_of
from ahtbench.leaderboard.results import (
    ENTRIES_DIR,
    FLOOR_ROLE,
    Results,
    StoredSubmission,
    resolve_layouts,
)
from ahtbench.train.entries import ENTRIES

# The held-out behaviour-cloned proxy human of each layout: `human-proxy/<layout>-v1`.
PROXY_HUMAN = "human-proxy"
# Table 1 of the seed paper (Bansal et al.): proxy-human return on cramped_room, as printed there.
# BR(H_gamma) is ours; the paper has no figure for it.
PAPER_TABLE_1 = MappingProxyType(
    {
        "sp": "91.2 ± 3.1",
        "br8": "95.6 ± 2.2",
        "br16": "100.8 ± 2.5",
        "br32": "105.0 ± 2.0",
        "br-hspeed": "152",
    }
)
PAPER_LAYOUT = "cramped_room"
# Carroll et al. (2019), as published: mean return of both seats over 5 seeds, 400-step
# episodes, with *their* proxy human (BC on their test split; ours is trained anew, see
# docs). Read from human_aware_rl's result pickles, cited per entry; not computed by ahtbench.
CARROLL_PUBLISHED = MappingProxyType(
    {
        "sp": (
            "human_aware_rl data/ppo_runs/ppo_sp_models_performance.pickle",
            {
                "cramped_room": 104.0,
                "asymmetric_advantages": 70.3,
                "coordination_ring": 69.8,
                "forced_coordination": 30.6,
                "counter_circuit": 31.5,
            },
        ),
        "ppo-bc": (
            "human_aware_rl data/ppo_runs/ppo_bc_models_performance.pickle",
            {
                "cramped_room": 160.2,
                "asymmetric_advantages": 125.7,
                "coordination_ring": 128.1,
                "forced_coordination": 67.9,
                "counter_circuit": 63.5,
            },
        ),
    }
)


# -- the paper-style table ----------------------------------------------------------------------


@dataclass(frozen=True)
class ProxyHumanResult:
    """Mean sparse return with the proxy human on one layout, both seats' episodes pooled.

    For a reference entry it is over its training seeds: the mean of their means ± the SE
    across seeds (with one seed: that seed's episode SE), `episodes` in all.

    Attributes:
        training_seeds: the entry's seeds it is over, () for any other submission.
    """

    partner_id: str
    mean: float
    se: float
    episodes: int
    training_seeds: tuple[int, ...] = ()


@dataclass(frozen=True)
class TrainFit:
    """Mean sparse return with the entry's own training partners on one layout (the evaluator's
    seeds and episodes, every partner and speed equally weighted, both seats pooled): the mean
    over training seeds of each seed's mean ± the SE across seeds (one seed: ± its episode SE).

    Attributes:
        by_speed: for an entry trained at several speeds, the same mean at each speed.
    """

    mean: float
    se: float
    partners: int
    training_seeds: tuple[int, ...]
    by_speed: tuple[tuple[float, float], ...] = ()


def train_fit(results: Results, key: str, layout: str) -> TrainFit | None:
    """Entry `key`'s `TrainFit` on `layout` from the stored train-fit runs (None: none stored
    for its seed 0)."""
    from ahtbench.evaluate.train_fit import speed_of

    per_seed = {
        k: runs
        for (entry, k, lay), runs in sorted(results.train_fit.items())
        if entry == key and lay == layout and runs
    }
    if 0 not in per_seed:
        return None
    means = np.array([np.mean([r.mean() for r in runs.values()]) for runs in per_seed.values()])
    if len(means) > 1:
        se = float(means.std(ddof=1) / np.sqrt(len(means)))
    else:
        se = float(stats.mean_and_se(np.concatenate(list(per_seed[0].values())))[1])
    speeds = sorted({speed_of(label) for runs in per_seed.values() for label in runs}, reverse=True)
    by_speed = ()
    if len(speeds) > 1:
        by_speed = tuple(
            (
                p,
                float(
                    np.mean(
                        [
                            np.mean([r.mean() for lab, r in runs.items() if speed_of(lab) == p])
                            for runs in per_seed.values()
                        ]
                    )
                ),
            )
            for p in speeds
        )
    return TrainFit(float(means.mean()), se, len(per_seed[0]), tuple(per_seed), by_speed)


@dataclass(frozen=True)
class TrainingCost:
    """What training an entry took on one or more layouts (None: a manifest is missing).

    Attributes:
        sp_models: self-play agents trained for it (its partners; the SP entry is one).
        env_steps: environment steps of those self-play agents and of the entry itself.
        wall_s: their wall-clock training time in seconds.
    """

    sp_models: int | None
    env_steps: int | None
    wall_s: float | None

    def __add__(self, other: TrainingCost) -> TrainingCost:
        def add(a, b):
            return None if a is None or b is None else a + b

        return TrainingCost(
            add(self.sp_models, other.sp_models),
            add(self.env_steps, other.env_steps),
            add(self.wall_s, other.wall_s),
        )


MISSING_COST = TrainingCost(None, None, None)


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper-style table: a reference entry (in `ENTRIES` order, present or not)
    or another submission with proxy-human results.

    Attributes:
        results: layout -> result with the proxy human (None: not evaluated there); for an
            entry, over its training seeds.
        seeds: layout -> training seed -> that seed's result (entries only, else empty).
        costs: layout -> training cost; None for submissions that are not reference entries.
        paper: the seed paper's Table 1 figure (cramped_room), as printed there.
        fit: layout -> return with its own training partners (entries only).
        published: layout -> Carroll et al.'s published return (`CARROLL_PUBLISHED`).
    """

    label: str
    entry: str | None
    results: dict[str, ProxyHumanResult | None]
    costs: dict[str, TrainingCost] | None
    paper: str | None
    seeds: dict[str, dict[int, ProxyHumanResult]] = field(default_factory=dict)
    fit: dict[str, TrainFit | None] = field(default_factory=dict)
    published: dict[str, float] = field(default_factory=dict)

    @property
    def cost(self) -> TrainingCost | None:
        """The training cost summed over the table's layouts."""
        if self.costs is None:
            return None
        costs = list(self.costs.values())
        return sum(costs[1:], costs[0]) if costs else MISSING_COST


@dataclass(frozen=True)
class PaperTable:
    layouts: tuple[str, ...]
    rows: tuple[PaperRow, ...]
    provenance: Provenance


def paper_table(
    results: Results, layouts: Sequence[str] | None = None, entries_dir: Path = ENTRIES_DIR
) -> PaperTable:
    """Return with the held-out proxy human per layout and training cost, for the reference
    entries (rows SP ... BR(H_gamma): the mean over their stored training seeds ± the SE across
    seeds), then any other submission with such results (mean ± SE over episodes; floor rows
    labelled "(floor)")."""
    layouts = resolve_layouts(results, layouts)
    rows = []
    for entry in ENTRIES.values():
        subs = results.training_seeds(entry.key)
        seeds = {lay: _seed_results(subs, lay) for lay in layouts}
        rows.append(
            PaperRow(
                entry.label,
                entry.key,
                {lay: _over_seeds(seeds[lay]) for lay in layouts},
                {lay: training_cost(entries_dir, lay, entry.key) for lay in layouts},
                PAPER_TABLE_1.get(entry.key),
                {lay: found for lay, found in seeds.items() if found},
                {lay: train_fit(results, entry.key, lay) for lay in layouts},
                {
                    lay: CARROLL_PUBLISHED[entry.key][1][lay]
                    for lay in layouts
                    if entry.key in CARROLL_PUBLISHED and lay in CARROLL_PUBLISHED[entry.key][1]
                },
            )
        )
    for sub in results.ranked:
        if sub.entry:
            continue
        found = {lay: _proxy_human(sub, lay) for lay in layouts}
        if any(found.values()):
            label = f"{sub.name} (floor)" if sub.role == FLOOR_ROLE else sub.name
            rows.append(PaperRow(label, None, found, None, None))
    return PaperTable(layouts, tuple(rows), _provenance_of(results, layouts, [PROXY_HUMAN]))


def _proxy_human(sub: StoredSubmission, layout: str) -> ProxyHumanResult | None:
    partners = sorted(
        pid
        for (lay, pid), c in sub.categories.items()
        if lay == layout and c == PROXY_HUMAN and pid.startswith(f"{PROXY_HUMAN}/")
    )
    seats = [sub.cells.get((layout, pid, s)) for pid in partners for s in (0, 1)]
    if not partners or any(x is None for x in seats):
        return None
    returns = np.concatenate(seats)
    mean, se = stats.mean_and_se(returns)
    return ProxyHumanResult(", ".join(partners), float(mean), float(se), len(returns))


def _seed_results(subs: dict[int, StoredSubmission], layout: str) -> dict[int, ProxyHumanResult]:
    """Training seed -> its result with the proxy human, for the seeds stored on `layout`; none
    if seed 0 (the ranked entry) is not among them."""
    found = {k: _proxy_human(sub, layout) for k, sub in sorted(subs.items())}
    found = {k: r for k, r in found.items() if r is not None}
    return found if 0 in found else {}


def _over_seeds(seeds: dict[int, ProxyHumanResult]) -> ProxyHumanResult | None:
    """The mean over training seeds of their mean returns ± the SE across seeds (one seed: its
    own result)."""
    if not seeds:
        return None
    if len(seeds) == 1:
        ((k, only),) = seeds.items()
        return replace(only, training_seeds=(k,))
    means = np.array([r.mean for r in seeds.values()], np.float64)
    first = next(iter(seeds.values()))
    return ProxyHumanResult(
        first.partner_id,
        float(means.mean()),
        float(means.std(ddof=1) / np.sqrt(len(means))),
        sum(r.episodes for r in seeds.values()),
        tuple(seeds),
    )


_SP_ID = re.compile(r"^sp-s(?P<seed>[0-9]+)(-[a-z]+)?/")


def training_cost(entries_dir: Path, layout: str, key: str) -> TrainingCost:
    """Training cost of entry `key` on `layout` from its manifests: its self-play partners
    (``<layout>/population/sp-s<seed>``; counted for every entry that uses them) and itself.
    The SP entry is one self-play agent. Missing manifests give `MISSING_COST`."""
    manifest = _manifest(entries_dir / layout / f"{key}.pt")
    if manifest is None:
        return MISSING_COST
    steps, extra = manifest
    if not ENTRIES[key].is_best_response:
        return TrainingCost(1, steps, _wall(extra))
    cost = TrainingCost(0, steps, _wall(extra))
    partners = extra.get("partners")
    if not isinstance(partners, list):
        return MISSING_COST
    # A population seed counts once however many of its checkpoints are partners (FCP); a
    # partner that is no self-play agent (PPO_BC's BC human) is no PPO training of its own.
    seeds = sorted({int(m["seed"]) for m in map(_SP_ID.match, map(str, partners)) if m})
    for seed in seeds:
        sp = _manifest(entries_dir / layout / "population" / f"sp-s{seed}.pt")
        if not sp:
            return TrainingCost(len(seeds), None, None)
        cost += TrainingCost(1, sp[0], _wall(sp[1]))
    return cost


def _wall(extra: dict) -> float | None:
    value = extra.get("wall_time_s")
    return float(value) if isinstance(value, int | float) else None


def _manifest(path: Path) -> tuple[int, dict] | None:
    """(steps, extra) of a checkpoint's manifest, or None if there is none.

    With the weights present the manifest is checked by `nets.read_manifest` (sha256 and all);
    a manifest kept without its weights (a population member) is read as it is.
    """
    json_path = path.with_suffix(".json")
    if path.is_file():
        from ahtbench.nets import CheckpointError, read_manifest  # imports torch

        try:
            manifest = read_manifest(path)
        except CheckpointError:
            return None
        return int(manifest.steps), dict(manifest.extra)
    if json_path.is_file():
        try:
            raw = json.loads(json_path.read_text())
            return int(raw["steps"]), dict(raw.get("extra") or {})
        except (ValueError, KeyError, TypeError):
            return None
    return None


# -- learning curves ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Curve:
    """A learning curve: mean sparse return of finished training episodes over env steps."""

    label: str
    env_steps: np.ndarray
    episode_return: np.ndarray


def learning_curves(
    layouts: Sequence[str], entries_dir: Path = ENTRIES_DIR
) -> dict[str, tuple[Curve, ...]]:
    """layout -> the curves of the reference entries that have one (``<layout>/<key>.csv``)."""
    out = {}
    for layout in layouts:
        curves = []
        for entry in ENTRIES.values():
            path = entries_dir / layout / f"{entry.key}.csv"
            if not path.is_file():
                continue
            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
            try:
                xy = np.array(
                    [(float(r["env_steps"]), float(r["episode_return"])) for r in rows], np.float64
                ).reshape(-1, 2)
            except (KeyError, ValueError):
                continue
            xy = xy[np.isfinite(xy).all(axis=1)]
            if len(xy):
                curves.append(Curve(entry.label, xy[:, 0], xy[:, 1]))
        if curves:
            out[layout] = tuple(curves)
    return out
