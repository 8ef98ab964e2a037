"""Cross-play of one submission with every held-out partner: plan, play, store, summarize.

The unit of work is a *pair*: one partner on one layout, played as one batch of 2N games with
fixed seeds: games [0, N) put the submission in seat 0, games [N, 2N) in seat 1. The game seed
depends only on the evaluation seed and the layout (`game_seed`), so every partner is met from
the same initial states and the submission cannot tell partners apart by what it is given. The
submission and the partner are each reset once per pair and answer one `act` call per step for
the whole batch (the observation is always from the agent's own seat, so a batch may mix
seats). A pair's
numbers depend only on (submission, partner, layout, N, seed), never on which other pairs are
evaluated, in which order, or by how many workers. Each seat of a pair is one run in the store;
both runs commit in one transaction when the pair finishes, so an interrupted evaluation resumes
where it stopped with the same final numbers.

Scores are normalized by reference returns (see `ahtbench.stats.normalized_scores`): the best
mean return a reference entry reached with the partner. The scripted chef is the built-in
reference; it is evaluated (once per results file) with the default episodes and seed for every
partner that has no reference result yet.
"""

from ahtbench.evaluate.config import (
    BOOTSTRAP_REPS,
    DEFAULT_DB,
    DEFAULT_EPISODES,
    DEFAULT_PARTNERS_MODULE,
    DEFAULT_SEED,
    HELD_OUT,
    STATS_SEED,
    EvalConfig,
)
from ahtbench.evaluate.pairs import Pair, PairOutcome, game_seed, partner_seed, play_pair
from ahtbench.evaluate.partner_set import PartnerSet
from ahtbench.evaluate.references import REFERENCES, Reference, _reference_returns
from ahtbench.evaluate.run import Evaluation, Progress, evaluate, resolve_layouts
from ahtbench.evaluate.summary import summarize
from ahtbench.evaluate.workers import Task, play_tasks

__all__ = [
    "BOOTSTRAP_REPS",
    "DEFAULT_DB",
    "DEFAULT_EPISODES",
    "DEFAULT_PARTNERS_MODULE",
    "DEFAULT_SEED",
    "HELD_OUT",
    "REFERENCES",
    "STATS_SEED",
    "EvalConfig",
    "Evaluation",
    "Pair",
    "PairOutcome",
    "PartnerSet",
    "Progress",
    "Reference",
    "Task",
    "evaluate",
    "game_seed",
    "partner_seed",
    "play_pair",
    "play_tasks",
    "resolve_layouts",
    "summarize",
    "_reference_returns",
]
