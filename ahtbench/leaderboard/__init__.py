"""The leaderboard as plain data: rankings, the paper-style table and paired comparisons, each a
pure function of results stores (plus, for training cost and learning curves, the manifests and
curves of the reference entries).

What is shown:

* **Which submissions.** Results files are merged (the same submission stored in two files counts
  once, from the first file). One (ahtbench version, partner-set version) is shown: the running
  code's where the files have results for it, else the one with the most submissions; of
  several submissions with one name, the newest. Everything else is counted as hidden.
* **Reference entries** are the entries of `ahtbench.train.entries.ENTRIES`, evaluated as
  ``agents/reference/<key>.py`` under their labels (``SP``, ``BR(8)``, ...): their training
  seed 0. They are ranked like any other submission and marked as references. Their training
  seeds 1 and 2 (the same file with ``--agent-seed k``, stored as ``<label> seed <k>``, proxy
  human only) are never ranked; the paper-style table averages the three seeds.
* **Normalizers** are the submissions stored with ``is_reference`` (the built-in scripted chef,
  and anything evaluated with ``--reference``) except the floor. They set each task's reference
  return `R_ref` (the best mean return any of them reached with the partner on the layout,
  seats weighted equally, both seats needed: the evaluator's rule) and are not ranked.
* **Floor rows** are the floor reference (``reference:floor``, the always-stay agent, whose
  returns are each task's `R_floor`) and the random example agent
  (``agents/examples/random_agent.py``). They are ranked like submissions and marked ``floor``,
  so a reader sees where doing nothing lands.
* **Statistics** are the evaluator's (`stats.aggregate`): per submission, the two-level
  bootstrap (partners within each layout and category, then episodes) or, with
  ``ci="episodes"``, the episode bootstrap, over its (partner, layout, seat) cells with
  ``BOOTSTRAP_REPS`` resamples and ``random_state=STATS_SEED``, so a submission evaluated once
  has exactly the numbers its evaluation summary printed. Every finished episode in the store
  counts (a cell evaluated twice pools both runs).

The package: `results` (loading and merging), `ranking`, `paper` (and learning curves),
`compare`, `refresh`, `audit` (the held-out partners); the formats (`views`, `tables`,
`charts`, `page`, `documents`) are re-exported by `ahtbench.leaderboard.formats`.
"""

from ahtbench.leaderboard.audit import PartnerAudit, audit_partners
from ahtbench.leaderboard.compare import (
    Comparison,
    ComparisonRow,
    compare,
    compare_chain,
)
from ahtbench.leaderboard.paper import (
    MISSING_COST,
    PAPER_LAYOUT,
    PAPER_TABLE_1,
    PROXY_HUMAN,
    Curve,
    PaperRow,
    PaperTable,
    ProxyHumanResult,
    TrainingCost,
    learning_curves,
    paper_table,
    training_cost,
)
from ahtbench.leaderboard.ranking import (
    SEED_SEARCH,
    Leaderboard,
    Provenance,
    Row,
    Task,
    evaluation_seeds,
    leaderboard,
)
from ahtbench.leaderboard.refresh import (
    SEED_PARTNERS,
    RefreshPlan,
    RefreshRun,
    compact,
    evaluate_run,
    refresh,
    refresh_plan,
)
from ahtbench.leaderboard.results import (
    BUNDLED_DB,
    BUNDLED_DIR,
    ENTRIES_DIR,
    FLOOR_ROLE,
    LAYOUTS_ORDER,
    NORMALIZER,
    RANDOM_AGENT,
    RANDOM_FLOOR_NAME,
    REFERENCE,
    SEED_ROLE,
    SUBMISSION,
    USER_DB,
    Cell,
    Results,
    StoredSubmission,
    TaskKey,
    current_versions,
    default_db_paths,
    load_results,
    resolve_categories,
    resolve_layouts,
)
from ahtbench.overcooked.layouts import LAYOUTS

__all__ = [
    "PartnerAudit",
    "audit_partners",
    "BUNDLED_DB",
    "BUNDLED_DIR",
    "Cell",
    "Comparison",
    "ComparisonRow",
    "Curve",
    "ENTRIES_DIR",
    "FLOOR_ROLE",
    "LAYOUTS",
    "LAYOUTS_ORDER",
    "Leaderboard",
    "MISSING_COST",
    "NORMALIZER",
    "PAPER_LAYOUT",
    "PAPER_TABLE_1",
    "PROXY_HUMAN",
    "PaperRow",
    "PaperTable",
    "Provenance",
    "ProxyHumanResult",
    "RANDOM_AGENT",
    "RANDOM_FLOOR_NAME",
    "REFERENCE",
    "RefreshPlan",
    "Results",
    "Row",
    "SEED_SEARCH",
    "SEED_ROLE",
    "SUBMISSION",
    "StoredSubmission",
    "Task",
    "TaskKey",
    "TrainingCost",
    "USER_DB",
    "compare",
    "compare_chain",
    "current_versions",
    "default_db_paths",
    "evaluation_seeds",
    "leaderboard",
    "learning_curves",
    "load_results",
    "paper_table",
    "RefreshRun",
    "SEED_PARTNERS",
    "compact",
    "evaluate_run",
    "refresh",
    "refresh_plan",
    "resolve_categories",
    "resolve_layouts",
    "training_cost",
]
