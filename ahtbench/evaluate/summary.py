"""The JSON-ready summary of one submission's results: a function of the store."""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict

import numpy as np

from ahtbench import __version__, stats
from ahtbench.evaluate.config import BOOTSTRAP_REPS, STATS_SEED
from ahtbench.evaluate.pairs import Pair
from ahtbench.evaluate.references import (
    REFERENCES,
    Reference,
    _reference_returns,
    floor_returns,
    with_floor,
)
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.store import Store


def summarize(
    store: Store,
    submission_id: int,
    pairs: Sequence[Pair],
    partner_set_version: str,
    references: Sequence[Reference] = REFERENCES,
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
    ci: str = stats.CI_PARTNERS,
) -> dict:
    """The JSON-ready summary of a submission's results on `pairs`: a function of the store.

    Scores are computed here, from the stored episodes and the stored reference and floor runs,
    so results stored before a change of the score are re-scored without replaying them.

    Args:
        ci: how the aggregates' CIs resample: `stats.CI_PARTNERS` (partners within each
            layout and category, then episodes) or `stats.CI_EPISODES` (episodes only).

    Returns:
        dict with "cells" (one per partner, layout, seat: mean, se, 95% bootstrap CI over its
        episodes), "tasks" (one per partner and layout: mean return, reference and floor return,
        normalized score, informative or not), "uninformative" (the tasks left out of normalized
        scores), and "overall", "categories", "layouts" (mean return, normalized mean, IQM,
        each with a 95% bootstrap CI), plus provenance and the score's definition
        ("normalizer").
    """
    df = store.episodes([submission_id])
    keys = {(p.partner_id, p.layout, p.seed, p.episodes) for p in pairs}
    df = df[[k in keys for k in zip(df.partner_id, df.layout, df.seed, df.episodes, strict=True)]]
    order = sorted(pairs, key=lambda p: (p.layout, p.partner_id))
    index = {(p.partner_id, p.layout): t for t, p in enumerate(order)}
    n = pairs[0].episodes
    returns = np.zeros((len(order), 2, n))
    counts = np.zeros((len(order), 2), np.int64)
    for (partner_id, layout, seat), group in df.groupby(["partner_id", "layout", "seat"]):
        t = index[(partner_id, layout)]
        returns[t, seat] = group.sort_values("episode")["return"].to_numpy()
        counts[t, seat] = len(group)
    if (counts != n).any():
        raise RuntimeError("the store lacks finished runs for some pairs of this evaluation")
    references = with_floor(references)
    refs = _reference_returns(store, partner_set_version, references)
    floor_refs = floor_returns(store, partner_set_version, references)
    normalizers = np.array([refs.get((p.partner_id, p.layout), np.nan) for p in order])
    floors = np.array([floor_refs.get((p.partner_id, p.layout), np.nan) for p in order])
    informative = stats.informative(normalizers, floors)
    groups = {"all": range(len(order))}
    categories = sorted({p.category for p in order})
    layouts = list(dict.fromkeys(p.layout for p in sorted(order, key=_layout_rank)))
    groups |= {
        f"category:{c}": [t for t, p in enumerate(order) if p.category == c] for c in categories
    }
    groups |= {
        f"layout:{lay}": [t for t, p in enumerate(order) if p.layout == lay] for lay in layouts
    }
    groups |= {
        f"cell:{c}|{lay}": [t for t, p in enumerate(order) if p.category == c and p.layout == lay]
        for c in categories
        for lay in layouts
    }
    groups = {k: v for k, v in groups.items() if len(v)}
    # The two bootstraps draw from generators of their own: the aggregates' in a thread (numpy
    # draws without the GIL), beside the cells', so that the end of an evaluation uses both
    # cores.
    with ThreadPoolExecutor(1) as pool:
        aggregated = pool.submit(
            stats.aggregate,
            [list(r) for r in returns],
            normalizers,
            floors,
            [(p.layout, p.category) for p in order],
            groups,
            ci,
            reps,
            random_state,
        )
        cells = stats.cell_stats(returns, stats.bootstrap_cell_means(returns, reps, random_state))
        agg = aggregated.result()
    task_means = returns.mean(axis=(1, 2))
    scores = stats.normalized_scores(task_means, normalizers, floors)

    def clean(x):
        return None if x is None or (isinstance(x, float) and not np.isfinite(x)) else x

    def group_dict(g):
        return {
            k: (clean(v) if not isinstance(v, tuple) else [clean(u) for u in v])
            for k, v in asdict(g).items()
        }

    sub = store.submissions().set_index("id").loc[submission_id]
    return {
        "submission": {
            "id": int(submission_id),
            "name": sub["name"],
            "kind": sub["kind"],
            "path": sub["path"],
            "sha256": sub["sha256"],
            "fingerprint": sub["fingerprint"],
        },
        "ahtbench_version": __version__,
        "partner_set_version": partner_set_version,
        "episodes_per_seat": n,
        "layouts": layouts,
        "normalizer": stats.SCORE_DEFINITION,
        "ci": ci,
        "min_gap": stats.MIN_GAP,
        "uninformative": [
            {
                "partner_id": p.partner_id,
                "layout": p.layout,
                "reference_return": clean(float(normalizers[t])),
                "floor_return": clean(float(floors[t])),
            }
            for t, p in enumerate(order)
            if not informative[t]
        ],
        "overall": group_dict(agg["all"]),
        "categories": {c: group_dict(agg[f"category:{c}"]) for c in categories},
        "by_layout": {lay: group_dict(agg[f"layout:{lay}"]) for lay in layouts},
        "by_category_layout": {
            k[5:]: group_dict(v) for k, v in agg.items() if k.startswith("cell:")
        },
        "tasks": [
            {
                "partner_id": p.partner_id,
                "category": p.category,
                "layout": p.layout,
                "seed": p.seed,
                "mean_return": float(task_means[t]),
                "reference_return": clean(float(normalizers[t])),
                "floor_return": clean(float(floors[t])),
                "informative": bool(informative[t]),
                "normalized": clean(float(scores[t])),
            }
            for t, p in enumerate(order)
        ],
        "cells": [
            {
                "partner_id": p.partner_id,
                "category": p.category,
                "layout": p.layout,
                "seat": s,
                "seed": p.seed,
                "episodes": n,
                "mean": float(cells.mean[t, s]),
                "se": float(cells.se[t, s]),
                "ci": [float(cells.ci[t, s, 0]), float(cells.ci[t, s, 1])],
            }
            for t, p in enumerate(order)
            for s in (0, 1)
        ],
    }


def _layout_rank(pair: Pair) -> int:
    names = list(LAYOUTS)
    return names.index(pair.layout) if pair.layout in names else len(names)
