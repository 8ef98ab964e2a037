"""The reference entries and the training budgets: plain specs, no torch (the CLI lists them).

See `ahtbench.train.reference` for how each entry is trained.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

HELD_OUT_SP_SEEDS = (1000, 1001)
LOW_GAMMA_SEEDS = (100, 101, 102)
LOW_GAMMAS = (0.9, 0.95, 0.97)
SPEEDS = (0.0, 0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True)
class Budget:
    """Environment steps per agent and the rollout size for one budget."""

    name: str
    sp_steps: int
    br_steps: int
    games: int = 64
    rollout_steps: int = 128


BUDGETS = MappingProxyType(
    {
        "smoke": Budget(
            "smoke", sp_steps=4 * 32 * 16, br_steps=4 * 32 * 16, games=32, rollout_steps=16
        ),
        # What is bundled, sized to train all six entries of one layout (37 self-play agents,
        # five best responses) in about 20 min on 2 cores: 40 and 128 updates of 64 x 128 steps.
        "standard": Budget("standard", sp_steps=40 * 64 * 128, br_steps=128 * 64 * 128),
        "full": Budget("full", sp_steps=5_000_000, br_steps=10_000_000),
    }
)


@dataclass(frozen=True)
class Entry:
    """A reference entry: a best response to these train-visible self-play seeds (none: it is
    the self-play agent of seed 0), acting at these speeds."""

    key: str
    label: str
    partner_seeds: tuple[int, ...] = ()
    speeds: tuple[float, ...] = (1.0,)

    @property
    def is_best_response(self) -> bool:
        return bool(self.partner_seeds)


ENTRIES = MappingProxyType(
    {
        "sp": Entry("sp", "SP"),
        "br8": Entry("br8", "BR(8)", tuple(range(8))),
        "br16": Entry("br16", "BR(16)", tuple(range(16))),
        "br32": Entry("br32", "BR(32)", tuple(range(32))),
        "br-hspeed": Entry("br-hspeed", "BR(H_speed)", (0,), SPEEDS),
        "br-hgamma": Entry("br-hgamma", "BR(H_gamma)", LOW_GAMMA_SEEDS),
    }
)
