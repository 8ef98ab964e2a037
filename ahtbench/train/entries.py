"""The reference entries and the training budgets: plain specs, no torch (the CLI lists them).

See `ahtbench.train.reference` for how each entry is trained.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from types import MappingProxyType

HELD_OUT_SP_SEEDS = (1000, 1001)
LOW_GAMMA_SEEDS = (100, 101, 102)
LOW_GAMMAS = (0.9, 0.95, 0.97)
# The seed paper's H_speed prior: the SP partner acts with probability p = 1 or p = 0.
PAPER_SPEEDS = (1.0, 0.0)
# Our wider variant, kept as its own entry (BR(H_speed, 5 speeds)).
FIVE_SPEEDS = (0.0, 0.25, 0.5, 0.75, 1.0)
# Every entry is trained three times. For SP, training seed k is self-play agent k of the
# population; for a best response it is the PPO seed of its run (1 + k, so that seed 0 of
# every entry keeps the seed the first bundled best responses used).
TRAINING_SEEDS = (0, 1, 2)
# Self-play return (mean of the last updates' finished episodes) that every self-play agent
# must reach at the converged budget: Carroll et al.'s PPO self-play levels, rounded down.
SELF_PLAY_THRESHOLDS = MappingProxyType(
    {
        "cramped_room": 220.0,
        "asymmetric_advantages": 250.0,
        "coordination_ring": 220.0,
        "forced_coordination": 180.0,
        "counter_circuit": 120.0,
    }
)


@dataclass(frozen=True)
class Recipe:
    """What one layout's agents train with under a budget.

    Attributes:
        sp_steps: environment steps per self-play agent.
        br_steps: environment steps per best response.
        changes: (PPOConfig field, value) pairs changed from the trainer's defaults (JaxMARL's
            IPPO-FF), e.g. the shaping horizon or the entropy bonus; written into every
            manifest. Pairs, not a dict, so that a budget pickles to worker processes.
    """

    sp_steps: int
    br_steps: int
    changes: tuple[tuple[str, object], ...] = ()

    @property
    def ppo(self) -> dict:
        return dict(self.changes)


@dataclass(frozen=True)
class Budget:
    """Environment steps per agent and the rollout size for one budget, with per-layout
    recipe changes where the defaults do not train (see `recipe`)."""

    name: str
    sp_steps: int
    br_steps: int
    games: int = 64
    rollout_steps: int = 128
    layouts: tuple[tuple[str, Recipe], ...] = ()
    """(layout, Recipe) pairs replacing the budget's steps and PPO defaults on that layout"""

    def recipe(self, layout: str) -> Recipe:
        return dict(self.layouts).get(layout) or Recipe(self.sp_steps, self.br_steps)


BUDGETS = MappingProxyType(
    {
        "smoke": Budget(
            "smoke", sp_steps=4 * 32 * 16, br_steps=4 * 32 * 16, games=32, rollout_steps=16
        ),
        # What is bundled, sized to train all six entries of one layout (37 self-play agents,
        # five best responses) in about 20 min on 2 cores: 40 and 128 updates of 64 x 128 steps.
        "standard": Budget("standard", sp_steps=40 * 64 * 128, br_steps=128 * 64 * 128),
        # Trained to convergence: JaxMARL's IPPO-FF budget (5M env steps, shaping annealed over
        # the first half) reaches the self-play thresholds on cramped_room and
        # asymmetric_advantages, and on forced_coordination for most seeds (no change searched
        # did better). On counter_circuit it scores 0 (the shaping is gone before the first
        # delivery); there the shaping lasts the whole run, which is 8M steps: train-visible
        # seeds 0-3 then score 138-160 with themselves, where 6M steps plateaued at 114. On
        # coordination_ring half the entropy bonus had the most train-visible seeds at the
        # threshold of the 5M recipes searched (3 of 8, the defaults 2). README: Reference
        # entries.
        "full": Budget(
            "full",
            sp_steps=5_000_000,
            br_steps=10_000_000,
            layouts=(
                ("coordination_ring", Recipe(5_000_000, 10_000_000, (("ent_coef", 0.005),))),
                (
                    "counter_circuit",
                    Recipe(8_000_000, 10_000_000, (("shaped_reward_fraction", 1.0),)),
                ),
            ),
        ),
    }
)


# Population checkpoints kept besides each self-play agent's final weights (`train.population`):
# its initial random policy and the training checkpoint whose self-play return is nearest half
# of its final one, registered as train-visible partners `sp-s<seed>-<tag>/<layout>-v1`.
SNAPSHOT_TAGS = ("init", "half")
_SELF_PLAY_NAME = re.compile(r"^sp-s(?P<seed>[0-9]+)(?:-(?P<tag>[a-z]+))?$")


def self_play_partners(seeds, tags: Sequence[str] = ()) -> tuple[str, ...]:
    """Partner names of self-play agents `seeds`: the final agent, or each seed at `tags`
    (SNAPSHOT_TAGS, or "" for the final agent) in that order."""
    tags = tuple(tags) or ("",)
    return tuple(f"sp-s{s}" + (f"-{t}" if t else "") for s in seeds for t in tags)


def self_play_seed(name: str) -> int | None:
    """The population seed of a self-play partner name (`sp-s3`, `sp-s3-half`), else None."""
    match = _SELF_PLAY_NAME.match(name)
    return int(match["seed"]) if match else None


def partner_id(name: str, layout: str) -> str:
    """The registry id of partner `name` on `layout` (every training partner is version 1)."""
    return f"{name}/{layout}-v1"


@dataclass(frozen=True)
class Entry:
    """A reference entry: a best response to these train-visible partners (names without the
    layout, e.g. `sp-s3`, `sp-s3-half`, `bc-train`; none: it is the self-play agent of the
    training seed), each acting at these speeds."""

    key: str
    label: str
    partners: tuple[str, ...] = ()
    speeds: tuple[float, ...] = (1.0,)

    @property
    def is_best_response(self) -> bool:
        return bool(self.partners)

    @property
    def self_play_seeds(self) -> tuple[int, ...]:
        """The population seeds its partners come from (sorted, each once)."""
        seeds = {self_play_seed(n) for n in self.partners}
        return tuple(sorted(s for s in seeds if s is not None))

    def partner_ids(self, layout: str) -> list[str]:
        return [partner_id(n, layout) for n in self.partners]

    def checkpoint_name(self, training_seed: int) -> str:
        """`<key>.pt` for training seed 0 (the one the leaderboard ranks), else
        `<key>-seed<k>.pt`."""
        return f"{self.key}.pt" if training_seed == 0 else f"{self.key}-seed{training_seed}.pt"

    def agent_file(self, training_seed: int) -> str:
        """The agent file in agents/reference that loads `checkpoint_name(training_seed)`."""
        return self.checkpoint_name(training_seed).removesuffix(".pt") + ".py"

    def seed_label(self, training_seed: int) -> str:
        """The name its training seed is stored under: the label for seed 0 (the ranked one),
        else ``<label> seed <k>``."""
        return self.label if training_seed == 0 else f"{self.label} seed {training_seed}"


ENTRIES = MappingProxyType(
    {
        "sp": Entry("sp", "SP"),
        "br8": Entry("br8", "BR(8)", self_play_partners(range(8))),
        "br16": Entry("br16", "BR(16)", self_play_partners(range(16))),
        "br32": Entry("br32", "BR(32)", self_play_partners(range(32))),
        "br-hspeed": Entry("br-hspeed", "BR(H_speed)", self_play_partners([0]), PAPER_SPEEDS),
        "br-hspeed5": Entry(
            "br-hspeed5", "BR(H_speed, 5 speeds)", self_play_partners([0]), FIVE_SPEEDS
        ),
        "br-hgamma": Entry("br-hgamma", "BR(H_gamma)", self_play_partners(LOW_GAMMA_SEEDS)),
        # Carroll et al. (2019): a best response to the behaviour-cloned human of the train
        # split, played as the held-out proxy human is (stochastic, with the anti-stuck rule).
        "ppo-bc": Entry("ppo-bc", "PPO_BC", ("bc-train",)),
        # Strouse et al. (2021), Fictitious Co-Play: a best response to train-visible self-play
        # seeds 0-7, each at its initial policy, its half-return checkpoint and its final one.
        "fcp": Entry("fcp", "FCP(8)", self_play_partners(range(8), (*SNAPSHOT_TAGS, ""))),
    }
)
