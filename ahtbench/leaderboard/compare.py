"""Paired comparison of two submissions, per partner category."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ahtbench import stats
from ahtbench.errors import UserError
from ahtbench.evaluate import BOOTSTRAP_REPS, STATS_SEED
from ahtbench.leaderboard.ranking import Provenance, _provenance_of
from ahtbench.leaderboard.results import Results, resolve_categories, resolve_layouts

# -- comparing two submissions ------------------------------------------------------------------


@dataclass(frozen=True)
class ComparisonRow:
    """A minus B over the (partner, layout, seat) cells of one group that both have.

    Attributes:
        group: a partner category or "all".
        returns: difference of mean returns.
        normalized: difference of normalized scores (per cell: (cell mean - R_floor) / (R_ref -
            R_floor) of its task; cells of uninformative tasks are left out).
    """

    group: str
    returns: stats.PairedDifference
    normalized: stats.PairedDifference


@dataclass(frozen=True)
class Comparison:
    a: str
    b: str
    layouts: tuple[str, ...]
    rows: tuple[ComparisonRow, ...]
    provenance: Provenance

    @property
    def overall(self) -> ComparisonRow:
        """The row over every shared cell (group "all", always the last)."""
        return self.rows[-1]


def compare(
    results: Results,
    a: str,
    b: str,
    layouts: Sequence[str] | None = None,
    categories: Sequence[str] | None = None,
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
) -> Comparison:
    """Per-category differences A - B with paired bootstrap CIs: pairs are the (partner, layout,
    seat) cells both were evaluated on, and each resample draws cells with replacement.

    Raises:
        UserError: an unknown name, or no cell in common.
    """
    sa, sb = results.get(a), results.get(b)
    layouts = resolve_layouts(results, layouts)
    categories = resolve_categories(results, categories)
    refs = results.reference_returns()
    floors = results.floor_returns()
    common = sorted(
        c
        for c in set(sa.cells) & set(sb.cells)
        if c[0] in layouts and sa.categories[c[:2]] in categories
    )
    if not common:
        raise UserError(
            f"{a} and {b} share no (partner, layout, seat) in this selection; evaluate both on "
            "the same layouts"
        )
    mean_a = np.array([sa.cells[c].mean() for c in common])
    mean_b = np.array([sb.cells[c].mean() for c in common])
    ref = np.array([refs.get(c[:2], math.nan) for c in common])
    floor = np.array([floors.get(c[:2], math.nan) for c in common])
    norm_a = stats.normalized_scores(mean_a, ref, floor)
    norm_b = stats.normalized_scores(mean_b, ref, floor)
    cats = np.array([sa.categories[c[:2]] for c in common])
    groups = [c for c in categories if (cats == c).any()] + ["all"]
    rows = []
    for group in groups:
        mask = np.ones(len(common), bool) if group == "all" else cats == group
        rows.append(
            ComparisonRow(
                group,
                stats.paired_difference(mean_a[mask], mean_b[mask], reps, random_state),
                stats.paired_difference(norm_a[mask], norm_b[mask], reps, random_state),
            )
        )
    return Comparison(a, b, layouts, tuple(rows), _provenance_of(results, layouts, categories))


def compare_chain(
    results: Results,
    names: Sequence[str],
    layouts: Sequence[str] | None = None,
    categories: Sequence[str] | None = None,
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
) -> tuple[Comparison, ...]:
    """Whether an ordering ``names[0] < names[1] < ...`` holds: each consecutive pair compared
    as `compare` does, the later minus the earlier (``Comparison.a`` is the later one).

    Raises:
        UserError: fewer than two names, or as `compare`.
    """
    if len(names) < 2:
        raise UserError("--compare needs two names (A B), or more for an ordering (A B C ...)")
    return tuple(
        compare(results, later, earlier, layouts, categories, reps, random_state)
        for earlier, later in zip(names, names[1:], strict=False)
    )
