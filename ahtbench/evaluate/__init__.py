"""Cross-play of one submission with every held-out partner: plan, play, store, summarize.

A *pair* is one partner on one layout: 2N games with fixed seeds, N with the submission in
seat 0 and N in seat 1. The game seed depends only on the evaluation seed and the layout
(`game_seed`), so every partner is met from the same initial states. The unit of work is a
*layout batch* (`play_layout`): all pairs of a layout at once, the submission reset once and
answering one `act` call per step for every partner's games (mixed, with no partner identity;
the observation is always from its own seat, so a batch mixes seats), each partner acting on its
own 2N games. Each seat of a pair is one run in the store; all runs of a layout commit in one
transaction when its batch finishes, so a killed evaluation loses at most the layouts in flight
and resumes with the same final numbers. A pair's games are those that playing the pair alone
(`play_pair`) gives whenever the submission's action in a game depends only on that game; a
submission drawing from one random stream over its whole batch gets other draws, so its numbers
depend on which pairs of the layout were played together (reruns of one command match).

A partner's normalized score is (R - R_floor) / (R_ref - R_floor) (see
`ahtbench.stats.normalized_scores`): R_floor is the partner's return with the floor reference
(the always-stay agent), R_ref the best mean return any other reference reached with it. The
built-in references are the scripted chef and the floor; each is evaluated (once per results
file) with the default episodes and seed for every partner that has no result of its kind yet.
Scores are computed from the stored episodes when the summary is made.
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
from ahtbench.evaluate.layout_batch import LayoutOutcome, TimeSplit, game_slots, play_layout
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
    "LayoutOutcome",
    "Pair",
    "PairOutcome",
    "PartnerSet",
    "Progress",
    "Reference",
    "Task",
    "TimeSplit",
    "evaluate",
    "game_seed",
    "game_slots",
    "partner_seed",
    "play_layout",
    "play_pair",
    "play_tasks",
    "resolve_layouts",
    "summarize",
    "_reference_returns",
]
