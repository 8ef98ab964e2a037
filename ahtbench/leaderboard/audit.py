"""The partner audit: for every held-out partner in the results, what it achieves alone
(`R_floor`), with the chef, with the best reference (`R_ref`), how far apart the reference
entries are with it, and whether it is informative (can tell agents apart)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ahtbench import stats
from ahtbench.evaluate.references import CHEF
from ahtbench.leaderboard.results import (
    REFERENCE,
    Results,
    StoredSubmission,
    TaskKey,
    _category_rank,
    layout_order,
    resolve_layouts,
)


@dataclass(frozen=True)
class PartnerAudit:
    """One held-out partner on its layout.

    Attributes:
        floor_return: `R_floor`, its mean return with the always-stay agent (NaN: no floor run).
        chef_return: its mean return with the scripted chef (NaN: no chef run).
        reference_return: `R_ref`, the best mean return of any reference but the floor.
        entry_returns: reference entry label -> its mean return with the partner.
    """

    layout: str
    partner_id: str
    category: str
    floor_return: float
    chef_return: float
    reference_return: float
    entry_returns: dict[str, float]

    @property
    def gap(self) -> float:
        """R_ref - R_floor: what the best reference adds to the partner alone."""
        return self.reference_return - self.floor_return

    @property
    def informative(self) -> bool:
        return bool(stats.informative(self.reference_return, self.floor_return))

    @property
    def best_entry(self) -> str | None:
        """The reference entry with the highest return with the partner."""
        return max(self.entry_returns, key=self.entry_returns.get, default=None)

    @property
    def entry_spread(self) -> float:
        """Highest minus lowest reference entry return (NaN with fewer than two entries)."""
        values = list(self.entry_returns.values())
        return max(values) - min(values) if len(values) > 1 else math.nan

    def to_dict(self) -> dict:
        def clean(x: float) -> float | None:
            return x if math.isfinite(x) else None

        return {
            "layout": self.layout,
            "partner_id": self.partner_id,
            "category": self.category,
            "floor_return": clean(self.floor_return),
            "chef_return": clean(self.chef_return),
            "reference_return": clean(self.reference_return),
            "gap": clean(self.gap),
            "informative": self.informative,
            "best_entry": self.best_entry,
            "entry_spread": clean(self.entry_spread),
            "entry_returns": self.entry_returns,
        }


def audit_partners(
    results: Results, layouts: Sequence[str] | None = None
) -> tuple[PartnerAudit, ...]:
    """Every held-out partner with results on `layouts` (default: all), in the leaderboard's
    order (layout, category, id).

    Raises:
        UserError: an unknown layout or one without results.
    """
    layouts = resolve_layouts(results, layouts)
    refs = results.reference_returns()
    floors = results.floor_returns()
    chef = next((s for s in results.normalizers if s.name == CHEF.name), None)
    entries = [s for s in results.ranked if s.role == REFERENCE]
    kinds: dict[TaskKey, str] = {}
    for s in results.submissions:
        kinds |= s.categories
    every = results.categories()
    tasks = {t for s in results.submissions for t in s.tasks(layouts, every)}
    order = sorted(tasks, key=lambda t: (layout_order(t[0]), _category_rank(kinds[t]), t[1]))
    audits = []
    for task in order:
        audits.append(
            PartnerAudit(
                layout=task[0],
                partner_id=task[1],
                category=kinds[task],
                floor_return=floors.get(task, math.nan),
                chef_return=chef.task_mean(task) if chef and _has(chef, task) else math.nan,
                reference_return=refs.get(task, math.nan),
                entry_returns={s.name: s.task_mean(task) for s in entries if _has(s, task)},
            )
        )
    return tuple(audits)


def _has(sub: StoredSubmission, task: TaskKey) -> bool:
    """Whether `sub` has both seats with the partner."""
    return all((*task, seat) in sub.cells for seat in (0, 1))
