"""The held-out partner set of a custom kitchen: a function of (kitchen hash, set version).

For a registered kitchen it holds every held-out scripted family of the classic set that is
defined there (the chef and its slowed, delayed, myopic, noisy and biased variants), the floor
partners, and two self-play partners of the reserved held-out seeds, trained on demand with a
budget's default recipe and cached under the kitchen's folder by layout hash, set version and
budget (the second evaluation trains nothing). There is no behaviour-cloned proxy human: there
are no human games on a custom kitchen.

`evaluate` names the set by a registry string, ``ahtbench.kitchens.partner_set:<kitchen>/<budget>``
(``none`` for no self-play partners), that `PartnerSet` and every worker rebuild it from; its
version is ``kitchen-<N>`` plus the fingerprint of its specs, so each kitchen's set is versioned
and fingerprinted on its own, as the classic set is.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from ahtbench.errors import UserError
from ahtbench.kitchens.check import counters_in_reach
from ahtbench.kitchens.registry import kitchen_dir
from ahtbench.overcooked.layouts import get_layout
from ahtbench.partners import Category, PartnerRegistry, Split, scripted_spec, spec_from_dict
from ahtbench.partners.registry import FLOOR_FAMILIES, SCRIPTED_FAMILIES

# Bump whenever the families or the self-play recipe of a kitchen's set change.
KITCHEN_PARTNER_SET_VERSION = "1"
MODULE = "ahtbench.kitchens.partner_set"
NO_SELF_PLAY = "none"
NO_HUMAN_PROXY = "no human-proxy partner on {kitchen}: there are no human games on that kitchen"
# Families that put items on counters other than hand-offs need a counter a cook can reach.
_NEED_COUNTERS = ("chef-put-onion-everywhere", "chef-put-dish-everywhere")


@dataclass(frozen=True)
class KitchenPartners:
    """One kitchen's partner set, with the attributes `PartnerSet` reads from a registry module.

    Attributes:
        PARTNERS: id -> spec, sorted by id.
        PARTNER_SET_VERSION: ``kitchen-<N>``.
    """

    registry: PartnerRegistry
    PARTNERS: Mapping
    PARTNER_SET_VERSION: str

    def build(self, partner_id: str):
        return self.registry.build(partner_id)

    def fingerprint(self) -> str:
        return self.registry.fingerprint()


def registry_name(kitchen: str, budget: str | None) -> str:
    """The registry string of a kitchen's set; `budget` None: without self-play partners."""
    return f"{MODULE}:{kitchen}/{budget or NO_SELF_PLAY}"


def partner_registry(argument: str) -> KitchenPartners:
    """The set named by ``<kitchen>/<budget>`` (what `PartnerSet` calls for a registry string)."""
    kitchen, _, budget = argument.partition("/")
    layout = get_layout(kitchen)
    registry = PartnerRegistry()
    for spec in scripted_specs(layout.name):
        registry.register(spec)
    if budget != NO_SELF_PLAY:
        index = self_play_index(kitchen, budget)
        if not index.is_file():
            raise UserError(
                f"the self-play partners of kitchen {kitchen!r} ({budget} budget) are not "
                "trained; evaluate on the grid file to train them, or pass --no-train"
            )
        for d in json.loads(index.read_text()):
            registry.register(spec_from_dict(d))
    return KitchenPartners(registry, registry.specs, f"kitchen-{KITCHEN_PARTNER_SET_VERSION}")


def scripted_specs(kitchen: str) -> list:
    """The held-out scripted and floor partners of the classic set that are defined on the
    kitchen, as specs on it."""
    layout = get_layout(kitchen)
    specs = []
    for family, category, split, params, text in SCRIPTED_FAMILIES:
        if split != Split.HELD_OUT:
            continue
        if family in _NEED_COUNTERS and counters_in_reach(layout) == 0:
            continue
        specs.append(scripted_spec(family, kitchen, category, split, description=text, **params))
    for family, factory, text in FLOOR_FAMILIES:
        specs.append(
            scripted_spec(
                family, kitchen, Category.FLOOR, Split.HELD_OUT, factory=factory, description=text
            )
        )
    return specs


def self_play_dir(kitchen: str, budget: str) -> Path:
    """Where a kitchen's held-out self-play partners of one budget are kept."""
    return kitchen_dir(kitchen) / f"partners-v{KITCHEN_PARTNER_SET_VERSION}" / budget


def self_play_index(kitchen: str, budget: str) -> Path:
    return self_play_dir(kitchen, budget) / "self-play.json"


def self_play_estimate_s(kitchen: str, budget: str) -> tuple[int, float]:
    """(env steps, seconds on 2 cores) that training a kitchen's self-play partners takes."""
    from ahtbench.train.entries import BUDGETS, HELD_OUT_SP_SEEDS
    from ahtbench.train.plan import POPULATION_STEPS_PER_S

    steps = BUDGETS[budget].recipe(kitchen).sp_steps * len(HELD_OUT_SP_SEEDS)
    return steps, steps / POPULATION_STEPS_PER_S


def self_play_family(seed: int, budget: str) -> str:
    """``sp-s<seed>`` at the full budget, ``sp-s<seed>-<budget>`` at any other, so that a
    partner's id says when it was trained on a smaller budget."""
    return f"sp-s{seed}" if budget == "full" else f"sp-s{seed}-{budget}"


def train_self_play_partners(
    kitchen: str, budget: str, progress: Callable[[dict], None] | None = None
) -> list[dict]:
    """Train the kitchen's held-out self-play partners (seeds HELD_OUT_SP_SEEDS) at `budget`'s
    default recipe and write their index; returns their spec dicts."""
    from ahtbench.train.entries import BUDGETS, HELD_OUT_SP_SEEDS
    from ahtbench.train.population import train_self_play

    folder = self_play_dir(kitchen, budget)
    trained = train_self_play(
        kitchen, HELD_OUT_SP_SEEDS, BUDGETS[budget], folder, held_out=True, progress=progress
    )
    specs = []
    for seed in HELD_OUT_SP_SEEDS:
        d = dict(trained[f"sp-s{seed}/{kitchen}-v1"])
        d["id"] = f"{self_play_family(seed, budget)}/{kitchen}-v1"
        d["asset"] = str((folder / f"sp-s{seed}.pt").resolve())
        d["params"] = {"checkpoint": d["asset"]}
        specs.append(d)
    index = self_play_index(kitchen, budget)
    fd, tmp = tempfile.mkstemp(dir=index.parent, prefix=".self-play-")
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(specs, indent=1) + "\n")
    os.replace(tmp, index)
    return specs


def prepare(
    kitchen: str,
    budget: str,
    train: bool,
    say: Callable[[str], None],
    progress: Callable[[dict], None] | None = None,
) -> str:
    """The registry string of a kitchen's set, its self-play partners trained first where they
    are missing (after `say` has told how long that takes); with `train` False, the set has no
    self-play partners."""
    if not train:
        say(f"kitchen {kitchen}: no self-play partners (--no-train)")
        return registry_name(kitchen, None)
    if not self_play_index(kitchen, budget).is_file():
        steps, seconds = self_play_estimate_s(kitchen, budget)
        say(
            f"kitchen {kitchen}: training its 2 held-out self-play partners at the {budget} "
            f"budget, {steps:,} env steps, about {_duration(seconds)} on 2 cores (once: they are "
            "cached; --no-train skips them)"
        )
        train_self_play_partners(kitchen, budget, progress)
    return registry_name(kitchen, budget)


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{max(1, round(seconds))} s"
    if seconds < 5400:
        return f"{round(seconds / 60)} min"
    return f"{seconds / 3600:.1f} h"
