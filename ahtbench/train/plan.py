"""What `train-reference` would train, without training: its runs, their env steps, whether each
is done, and the time they would take on 2 cores (`train-reference --plan`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ahtbench.train.entries import ENTRIES, HELD_OUT_SP_SEEDS, TRAINING_SEEDS, Budget
from ahtbench.train.population import agent_done, population_groups, population_seeds
from ahtbench.train.reference import entry_done
from ahtbench.train.runs import run_config

# Training rates on the 2-core reference machine with --threads 2, for `plan`'s estimates:
# populations from `ahtbench bench train --members 8 --threads 2 --steps 81920` (150.6k and
# 138.2k env steps/s in two runs on the 2-core AMD EPYC VM, 2026-12-24, with the rollout in C);
# best responses from the wall times in the manifests that `train-reference --budget standard
# --entries br-hspeed` wrote (docs/reference-entries.md), before the update became one C call.
POPULATION_STEPS_PER_S = 140_000
BEST_RESPONSE_STEPS_PER_S = 100_000


def plan(
    layouts: Sequence[str],
    entry_keys: Sequence[str],
    budget: Budget,
    out_root: Path,
    held_out_dir: Path | None = None,
    training_seeds: Sequence[int] = TRAINING_SEEDS,
) -> list[dict]:
    """What `train_reference` would train, without training: one row per run (a population
    group or a best response) with its env steps, whether it is already done, and an estimate
    of its wall time on 2 cores at the rates above."""
    rows = []
    for layout in layouts:
        recipe = budget.recipe(layout)
        config = run_config(layout, budget, "sp_steps")
        out = out_root / layout
        entries = [ENTRIES[k] for k in entry_keys]
        populations = [("self-play", population_seeds(entries, training_seeds), out / "population")]
        if held_out_dir is not None:
            populations.append(
                ("held-out self-play", list(HELD_OUT_SP_SEEDS), held_out_dir / layout)
            )
        for what, seeds, folder in populations:
            for group in population_groups(seeds):
                held = what != "self-play"
                done = all(agent_done(folder, config, s, held) for s in group)
                steps = recipe.sp_steps * len(group)
                rows.append(
                    _plan_row(
                        layout,
                        f"{what} seeds {seed_span(group)}",
                        steps,
                        done,
                        POPULATION_STEPS_PER_S,
                    )
                )
        for entry in entries:
            for k in training_seeds:
                path = out / entry.checkpoint_name(k)
                done = entry_done(path, layout, entry, budget, k, out / "population")
                if not entry.is_best_response:
                    rows.append(_plan_row(layout, f"{entry.label} seed {k} (copy)", 0, done, 1))
                    continue
                rows.append(
                    _plan_row(
                        layout,
                        f"{entry.label} seed {k}",
                        recipe.br_steps,
                        done,
                        BEST_RESPONSE_STEPS_PER_S,
                    )
                )
    return rows


def _plan_row(layout: str, what: str, steps: int, done: bool, rate: float) -> dict:
    return {
        "layout": layout,
        "run": what,
        "env_steps": steps,
        "done": done,
        "estimate_s": 0.0 if done else steps / rate,
    }


def seed_span(seeds: Sequence[int]) -> str:
    seeds = list(seeds)
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))
