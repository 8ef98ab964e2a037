"""The leaderboard as plain data: rankings, the paper-style table and paired comparisons, each a
pure function of results stores (plus, for training cost and learning curves, the manifests and
curves of the reference entries).

What is shown:

* **Which submissions.** Results files are merged (the same submission stored in two files counts
  once, from the first file). One (ahtbench version, partner-set version) is shown: the running
  code's where the files have results for it, else the one with the most submissions; of
  several submissions with one name, the newest. Everything else is counted as hidden.
* **Reference entries** are the six entries of `ahtbench.train.entries.ENTRIES`, evaluated as
  ``agents/reference/<key>.py`` under their labels (``SP``, ``BR(8)``, ...). They are ranked like
  any other submission and marked as references.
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
"""

from __future__ import annotations

import csv
import json
import math
import re
import sqlite3
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ahtbench import stats
from ahtbench.backends import LOCAL, BackendChoice
from ahtbench.errors import UserError
from ahtbench.evaluate import BOOTSTRAP_REPS, DEFAULT_DB, STATS_SEED, game_seed
from ahtbench.evaluate.references import FLOOR, NORMALIZER_DIGITS
from ahtbench.hashing import sha256_file
from ahtbench.overcooked.layouts import ALIASES, LAYOUTS
from ahtbench.partners import REPO_ROOT, Category
from ahtbench.store import Store
from ahtbench.train.entries import ENTRIES

BUNDLED_DIR = REPO_ROOT / "leaderboard"
BUNDLED_DB = BUNDLED_DIR / "results.sqlite"
USER_DB = Path(DEFAULT_DB)  # the evaluator's default, relative to the working directory
ENTRIES_DIR = REPO_ROOT / "agents" / "reference"
# The random example agent: a floor row wherever it is stored (matched by its file's sha256).
RANDOM_AGENT = REPO_ROOT / "agents" / "examples" / "random_agent.py"
RANDOM_FLOOR_NAME = "random"

# The held-out behaviour-cloned proxy human of each layout: `human-proxy/<layout>-v1`.
PROXY_HUMAN = "human-proxy"
# Evaluation seeds are recorded as per-layout hashes (`evaluate.game_seed`); seeds below this
# are recognised and shown as the number the user passed.
SEED_SEARCH = 1000

# Table 1 of the seed paper (Bansal et al.): proxy-human return on cramped_room, as printed there.
# BR(H_gamma) is ours; the paper has no figure for it.
PAPER_TABLE_1 = MappingProxyType(
    {
        "sp": "91.2 ± 3.1",
        "br8": "95.6 ± 2.2",
        "br16": "100.8 ± 2.5",
        "br32": "105.0 ± 2.0",
        "br-hspeed": "152",
    }
)
PAPER_LAYOUT = "cramped_room"

REFERENCE = "reference"
SUBMISSION = "submission"
NORMALIZER = "normalizer"
FLOOR_ROLE = "floor"

LAYOUTS_ORDER = {name: i for i, name in enumerate(LAYOUTS)}

Cell = tuple[str, str, int]  # (layout, partner id, seat)
TaskKey = tuple[str, str]  # (layout, partner id)


# -- loading ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StoredSubmission:
    """One shown submission and its finished episodes.

    Attributes:
        uid: "<file index>:<submission id>", unique over the merged files.
        name: its name in the store.
        role: REFERENCE (a reference entry), FLOOR_ROLE (the floor reference or the random
            example agent), SUBMISSION or NORMALIZER.
        kind: python, checkpoint or reference.
        fingerprint: sha256 over the agent and the files it loaded.
        entry: the reference entry's key (``sp``, ``br8``, ...) or None.
        cells: (layout, partner id, seat) -> (N,) float64 episode returns, every finished run
            pooled in store order.
        categories: (layout, partner id) -> partner category.
        run_seeds: (layout, seed) of every finished run.
        finished: ISO time of its newest finished run.
    """

    uid: str
    name: str
    role: str
    kind: str
    fingerprint: str
    entry: str | None
    cells: dict[Cell, np.ndarray]
    categories: dict[TaskKey, str]
    run_seeds: frozenset[tuple[str, int]]
    finished: str

    def tasks(self, layouts: Iterable[str], categories: Iterable[str]) -> list[TaskKey]:
        """(layout, partner) tasks with both seats stored, sorted as the evaluator sorts them."""
        layouts, categories = set(layouts), set(categories)
        return sorted(
            t
            for t, c in self.categories.items()
            if t[0] in layouts
            and c in categories
            and (t[0], t[1], 0) in self.cells
            and (t[0], t[1], 1) in self.cells
        )

    def task_mean(self, task: TaskKey) -> float:
        """Mean return with the partner: the mean of the two seats' means."""
        return float(np.mean([self.cells[(*task, s)].mean() for s in (0, 1)]))


@dataclass(frozen=True)
class Results:
    """Merged, filtered results of one or more stores: what every table is computed from.

    Attributes:
        submissions: the shown submissions (normalizers included), in store order.
        ahtbench_version, partner_set_version: the versions shown.
        sources: file names of the results files, in merge order.
        hidden: submissions not shown (other versions, or superseded by a newer one of the same
            name).
    """

    submissions: tuple[StoredSubmission, ...]
    ahtbench_version: str
    partner_set_version: str
    sources: tuple[str, ...]
    hidden: int

    @property
    def normalizers(self) -> tuple[StoredSubmission, ...]:
        return tuple(s for s in self.submissions if s.role == NORMALIZER)

    @property
    def floor(self) -> StoredSubmission | None:
        """The floor reference (the always-stay agent), if the results have it."""
        return next((s for s in self.submissions if s.name == FLOOR.name), None)

    @property
    def ranked(self) -> tuple[StoredSubmission, ...]:
        return tuple(s for s in self.submissions if s.role != NORMALIZER)

    def get(self, name: str) -> StoredSubmission:
        """The shown submission called `name`.

        Raises:
            UserError: no such name (the message lists the names).
        """
        for s in self.submissions:
            if s.name == name:
                return s
        names = ", ".join(sorted(s.name for s in self.submissions))
        raise UserError(f"no submission named {name!r} in the results; available: {names}")

    def reference_returns(self) -> dict[TaskKey, float]:
        """(layout, partner) -> best mean return (seats weighted equally) of any normalizer."""
        best: dict[TaskKey, float] = {}
        for s in self.normalizers:
            for task in s.tasks(LAYOUTS, self.categories()):
                best[task] = max(best.get(task, -math.inf), s.task_mean(task))
        return {task: round(mean, NORMALIZER_DIGITS) for task, mean in best.items()}

    def floor_returns(self) -> dict[TaskKey, float]:
        """(layout, partner) -> `R_floor`: the floor reference's mean return (seats weighted
        equally), what the partner achieves alone."""
        floor = self.floor
        if floor is None:
            return {}
        return {
            task: round(floor.task_mean(task), NORMALIZER_DIGITS)
            for task in floor.tasks(LAYOUTS, self.categories())
        }

    def layouts(self) -> tuple[str, ...]:
        """Layouts with results, in the classic order."""
        have = {cell[0] for s in self.ranked for cell in s.cells}
        return tuple(lay for lay in LAYOUTS if lay in have)

    def categories(self) -> tuple[str, ...]:
        """Partner categories with results, in `partners.Category` order."""
        have = {c for s in self.submissions for c in s.categories.values()}
        return tuple(sorted(have, key=_category_rank))


def default_db_paths() -> list[Path]:
    """The bundled results and, where it exists, the evaluator's default results file."""
    paths = [BUNDLED_DB] if BUNDLED_DB.is_file() else []
    if USER_DB.is_file() and USER_DB.resolve() != BUNDLED_DB.resolve():
        paths.append(USER_DB)
    if not paths:
        raise UserError(
            f"no results yet: neither {_shown(BUNDLED_DB)} nor {USER_DB} exists; "
            "evaluate an agent first (ahtbench evaluate agents/examples/random_agent.py)"
        )
    return paths


def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


def load_results(paths: Sequence[str | Path], versions: tuple[str, str] | None = None) -> Results:
    """Read and merge results files (see the module docstring for what is shown).

    Args:
        paths: results files, merged in this order.
        versions: the (ahtbench version, partner-set version) to show when the files have it
            (default: `current_versions()`); otherwise the pair with the most submissions
            (ties: the newest) is shown.

    Raises:
        UserError: a file that is missing, not a results file, or holds no finished runs.
    """
    import pandas as pd

    frames = []
    for i, path in enumerate(Path(p) for p in paths):
        if not path.is_file():
            raise UserError(
                f"results file {path} does not exist; evaluate an agent into it first "
                f"(ahtbench evaluate AGENT --db {path}) or pass another --db"
            )
        try:
            # One snapshot: evaluations writing meanwhile never leave runs without episodes.
            with Store(path, readonly=True) as store, store.snapshot():
                subs, eps, runs = store.submissions(), store.episodes(), store.runs()
        except (sqlite3.Error, pd.errors.DatabaseError) as err:
            raise UserError(
                f"results file {path} cannot be read ({err}); pass another --db"
            ) from None
        for df in (subs, eps, runs):
            col = "id" if df is subs else "submission_id"
            df["uid"] = [f"{i}:{x}" for x in df[col]]
            df["source"] = i
        frames.append((path.name, subs, eps, runs[runs["status"] == "done"]))
    sources = tuple(name for name, *_ in frames)
    subs = pd.concat([f[1] for f in frames], ignore_index=True)
    eps = pd.concat([f[2] for f in frames], ignore_index=True)
    runs = pd.concat([f[3] for f in frames], ignore_index=True)
    subs = subs[subs["uid"].isin(set(eps["uid"]))]
    if subs.empty:
        raise UserError(
            f"{', '.join(sources)} holds no finished runs yet; evaluate an agent first "
            "(ahtbench evaluate agents/examples/random_agent.py --db PATH)"
        )
    total = len(subs)
    key = ["name", "fingerprint", "ahtbench_version", "partner_set_version"]
    subs = subs.drop_duplicates(key, keep="first")
    subs = subs.sort_values(["created", "source", "id"])
    versions = _shown_versions(subs, current_versions() if versions is None else versions)
    same = (subs["ahtbench_version"] == versions[0]) & (subs["partner_set_version"] == versions[1])
    subs = subs[same].drop_duplicates("name", keep="last").sort_values(["source", "id"])
    shown = set(subs["uid"])
    eps = eps[eps["uid"].isin(shown)]
    finished = runs[runs["uid"].isin(shown)].groupby("uid")["finished"].max()

    cells: dict[str, dict[Cell, np.ndarray]] = {u: {} for u in shown}
    for (uid, layout, partner, seat), group in eps.groupby(
        ["uid", "layout", "partner_id", "seat"], sort=False
    ):
        cells[uid][(layout, partner, int(seat))] = group["return"].to_numpy(np.float64)
    categories: dict[str, dict[TaskKey, str]] = {u: {} for u in shown}
    seeds: dict[str, set] = {u: set() for u in shown}
    for uid, layout, partner, category, seed in (
        eps[["uid", "layout", "partner_id", "category", "seed"]].drop_duplicates().itertuples(False)
    ):
        categories[uid][(layout, partner)] = category
        seeds[uid].add((layout, int(seed)))

    submissions = []
    random_sha = sha256_file(RANDOM_AGENT) if RANDOM_AGENT.is_file() else None
    for row in subs.itertuples(index=False):
        entry = _entry_key(row.name, row.path)
        if row.name == FLOOR.name:
            role = FLOOR_ROLE
        elif row.is_reference:
            role = NORMALIZER
        elif entry:
            role = REFERENCE
        else:
            role = FLOOR_ROLE if row.sha256 == random_sha else SUBMISSION
        submissions.append(
            StoredSubmission(
                uid=row.uid,
                name=row.name,
                role=role,
                kind=row.kind,
                fingerprint=row.fingerprint,
                entry=entry,
                cells=cells[row.uid],
                categories=categories[row.uid],
                run_seeds=frozenset(seeds[row.uid]),
                finished=str(finished.get(row.uid, "")),
            )
        )
    return Results(tuple(submissions), *versions, sources, total - len(submissions))


def current_versions() -> tuple[str, str]:
    """(ahtbench version, partner-set version) of the code running now."""
    from ahtbench import __version__
    from ahtbench.evaluate import PartnerSet

    return __version__, PartnerSet().version


def _shown_versions(subs, preferred: tuple[str, str]) -> tuple[str, str]:
    cols = ["ahtbench_version", "partner_set_version"]
    counts = subs.groupby(cols).agg(n=("id", "size"), newest=("created", "max"))
    if tuple(preferred) in set(counts.index):
        return tuple(preferred)
    return tuple(counts.sort_values(["n", "newest"]).index[-1])


def _entry_key(name: str, path: str) -> str | None:
    """The key of the reference entry this submission is (its label and `<key>.py`), or None."""
    for entry in ENTRIES.values():
        if name == entry.label and Path(path).name == f"{entry.key}.py":
            return entry.key
    return None


def _category_rank(category: str) -> tuple[int, str]:
    order = [str(c) for c in Category]
    return (order.index(category) if category in order else len(order), category)


# -- selection ----------------------------------------------------------------------------------


def resolve_layouts(results: Results, requested: Sequence[str] | None) -> tuple[str, ...]:
    """Canonical layout names, in the classic order (default: every layout with results).

    Raises:
        UserError: an unknown layout, or one without results.
    """
    have = results.layouts()
    if not requested:
        return have
    names = []
    for name in requested:
        key = ALIASES.get(name, name)
        if key not in LAYOUTS:
            raise UserError(f"unknown layout {name!r}; choose from {', '.join(LAYOUTS)}")
        if key not in have:
            raise UserError(
                f"no results on {key} in {', '.join(results.sources)}; layouts with results: "
                f"{', '.join(have)}"
            )
        names.append(key)
    return tuple(lay for lay in LAYOUTS if lay in names)


def resolve_categories(results: Results, requested: Sequence[str] | None) -> tuple[str, ...]:
    """Partner categories, in `partners.Category` order (default: every category with results).

    Raises:
        UserError: an unknown category, or one without results.
    """
    have = results.categories()
    if not requested:
        return have
    known = [str(c) for c in Category]
    for name in requested:
        if name not in known:
            raise UserError(f"unknown partner category {name!r}; choose from {', '.join(known)}")
        if name not in have:
            raise UserError(
                f"no results with {name} partners; categories with results: {', '.join(have)}"
            )
    return tuple(c for c in have if c in requested)


# -- the ranking --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """One partner on one layout: a column of the cross-play matrix."""

    layout: str
    partner_id: str
    category: str
    reference_return: float  # R_ref; NaN without a reference result
    floor_return: float = math.nan  # R_floor; NaN without a floor result

    @property
    def informative(self) -> bool:
        """Whether normalized scores cover it: R_ref - R_floor of at least `stats.MIN_GAP`."""
        return bool(stats.informative(self.reference_return, self.floor_return))


@dataclass(frozen=True)
class Row:
    """One ranked submission.

    Attributes:
        rank: 1 = best; None for a submission that lacks some of the leaderboard's tasks (it is
            listed after the ranked ones, by its score on the tasks it has).
        overall: stats over all its tasks in the selection.
        categories, layouts: stats per partner category / layout (only groups it has).
        tasks: (layout, partner) -> (mean return, normalized score or NaN).
        episodes: its episodes in the selection.
    """

    rank: int | None
    submission: StoredSubmission
    overall: stats.GroupStats
    categories: dict[str, stats.GroupStats]
    layouts: dict[str, stats.GroupStats]
    tasks: dict[TaskKey, tuple[float, float]]
    episodes: int

    @property
    def name(self) -> str:
        return self.submission.name


@dataclass(frozen=True)
class Provenance:
    """Where the numbers come from (the leaderboard's footer).

    Attributes:
        episodes: episodes behind the shown rows.
        episodes_per_seat: distinct episode counts of the runs, e.g. (100,).
        seeds: evaluation seeds (the number passed to `ahtbench evaluate`), or the recorded run
            seed in hex where it is not one of the first SEED_SEARCH.
        date: day (UTC) of the newest finished run.
        normalizers: names of the normalizer submissions.
        ci: the bootstrap of the aggregates' CIs (`stats.CI_PARTNERS` or `stats.CI_EPISODES`).
        floor: name of the floor reference whose runs give R_floor ("" if none).
    """

    ahtbench_version: str
    partner_set_version: str
    episodes: int
    episodes_per_seat: tuple[int, ...]
    seeds: tuple[str, ...]
    date: str
    sources: tuple[str, ...]
    normalizers: tuple[str, ...]
    hidden: int
    reps: int = BOOTSTRAP_REPS
    random_state: int = STATS_SEED
    ci: str = stats.CI_PARTNERS
    floor: str = ""


@dataclass(frozen=True)
class Leaderboard:
    """Ranked rows over a selection of layouts and partner categories."""

    layouts: tuple[str, ...]
    categories: tuple[str, ...]
    tasks: tuple[Task, ...]
    rows: tuple[Row, ...]
    provenance: Provenance

    @property
    def uninformative(self) -> tuple[Task, ...]:
        """The tasks left out of normalized scores (R_ref - R_floor under `stats.MIN_GAP`, or
        no reference or floor result)."""
        return tuple(t for t in self.tasks if not t.informative)

    def below_floor(self) -> tuple[tuple[str, str], ...]:
        """(reference entry, layout) where the entry's normalized score is not above every floor
        row's: the layouts on which it learned nothing a floor agent would not do."""
        floors = [r for r in self.rows if r.submission.role == FLOOR_ROLE]
        out = []
        for r in self.rows:
            if r.submission.role != REFERENCE or not floors:
                continue
            for lay, g in r.layouts.items():
                floor_best = [f.layouts[lay].normalized for f in floors if lay in f.layouts]
                floor_best = [x for x in floor_best if math.isfinite(x)]
                if floor_best and not g.normalized > max(floor_best):
                    out.append((r.name, lay))
        return tuple(out)


def leaderboard(
    results: Results,
    layouts: Sequence[str] | None = None,
    categories: Sequence[str] | None = None,
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
    ci: str = stats.CI_PARTNERS,
) -> Leaderboard:
    """Rank every shown submission (normalizers aside, floor rows included) by its overall
    normalized score.

    A submission is ranked when it has every task of the selection (every partner on the chosen
    layouts and categories that any submission has); rows are ordered by normalized score, then
    mean return, then name.

    Args:
        ci: `stats.CI_PARTNERS` (two-level bootstrap, the default) or `stats.CI_EPISODES`.
    """
    layouts = resolve_layouts(results, layouts)
    categories = resolve_categories(results, categories)
    refs = results.reference_returns()
    floors = results.floor_returns()
    all_tasks = sorted({t for s in results.ranked for t in s.tasks(layouts, categories)})
    kinds = {}
    for s in results.submissions:
        kinds |= s.categories
    tasks = tuple(
        Task(
            lay,
            pid,
            kinds[(lay, pid)],
            _known(refs.get((lay, pid))),
            _known(floors.get((lay, pid))),
        )
        for lay, pid in sorted(
            all_tasks, key=lambda t: (LAYOUTS_ORDER[t[0]], _category_rank(kinds[t]), t[1])
        )
    )
    rows = []
    for sub in results.ranked:
        mine = sub.tasks(layouts, categories)
        if not mine:
            continue
        complete = len(mine) == len(tasks)
        rows.append(_row(sub, mine, refs, floors, reps, random_state, ci, complete))
    rows.sort(key=_row_order)
    ranked, rank = [], 0
    for row in rows:
        if row.rank is not None:
            rank += 1
            row = _with_rank(row, rank)
        ranked.append(row)
    provenance = _provenance_of(results, layouts, categories, reps, random_state, ci)
    return Leaderboard(layouts, categories, tasks, tuple(ranked), provenance)


def _known(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _row(
    sub: StoredSubmission,
    tasks: list[TaskKey],
    refs: dict[TaskKey, float],
    floors: dict[TaskKey, float],
    reps: int,
    random_state: int,
    ci: str,
    complete: bool,
) -> Row:
    # Same cells, strata and draws as `evaluate.summarize`: tasks sorted by (layout, partner),
    # seat 0 then seat 1, strata (layout, category), one `stats.aggregate` call.
    cells = [[sub.cells[(*t, s)] for s in (0, 1)] for t in tasks]
    cell_means = np.array([[c.mean() for c in task] for task in cells])
    normalizers = np.array([refs.get(t, math.nan) for t in tasks])
    floor_means = np.array([floors.get(t, math.nan) for t in tasks])
    cats = [sub.categories[t] for t in tasks]
    groups: dict[str, list[int]] = {"all": list(range(len(tasks)))}
    for c in sorted(set(cats), key=_category_rank):
        groups[f"category:{c}"] = [i for i, x in enumerate(cats) if x == c]
    for lay in [x for x in LAYOUTS if any(t[0] == x for t in tasks)]:
        groups[f"layout:{lay}"] = [i for i, t in enumerate(tasks) if t[0] == lay]
    strata = [(t[0], c) for t, c in zip(tasks, cats, strict=True)]
    agg = stats.aggregate(cells, normalizers, floor_means, strata, groups, ci, reps, random_state)
    task_means = cell_means.mean(axis=1)
    scores = stats.normalized_scores(task_means, normalizers, floor_means)
    return Row(
        rank=0 if complete else None,
        submission=sub,
        overall=agg["all"],
        categories={k[9:]: v for k, v in agg.items() if k.startswith("category:")},
        layouts={k[7:]: v for k, v in agg.items() if k.startswith("layout:")},
        tasks={t: (float(task_means[i]), float(scores[i])) for i, t in enumerate(tasks)},
        episodes=sum(len(c) for task in cells for c in task),
    )


def _row_order(row: Row) -> tuple:
    def desc(x: float) -> float:
        return -x if math.isfinite(x) else math.inf

    return (
        row.rank is None,
        desc(row.overall.normalized),
        desc(row.overall.mean_return),
        row.name,
    )


def _with_rank(row: Row, rank: int) -> Row:
    return replace(row, rank=rank)


def evaluation_seeds(run_seeds: Iterable[tuple[str, int]]) -> tuple[str, ...]:
    """The evaluation seeds behind recorded (layout, run seed) pairs, as text, sorted."""
    run_seeds = set(run_seeds)
    table = {
        (layout, game_seed(s, layout)): s
        for layout in {lay for lay, _ in run_seeds}
        for s in range(SEED_SEARCH)
    }
    known = sorted({table[k] for k in run_seeds if k in table})
    unknown = sorted({f"{seed:#x}" for k in run_seeds if k not in table for seed in [k[1]]})
    return tuple(str(s) for s in known) + tuple(unknown)


# -- the paper-style table ----------------------------------------------------------------------


@dataclass(frozen=True)
class ProxyHumanResult:
    """Mean sparse return with the proxy human on one layout, both seats' episodes pooled."""

    partner_id: str
    mean: float
    se: float
    episodes: int


@dataclass(frozen=True)
class TrainingCost:
    """What training an entry took on one or more layouts (None: a manifest is missing).

    Attributes:
        sp_models: self-play agents trained for it (its partners; the SP entry is one).
        env_steps: environment steps of those self-play agents and of the entry itself.
        wall_s: their wall-clock training time in seconds.
    """

    sp_models: int | None
    env_steps: int | None
    wall_s: float | None

    def __add__(self, other: TrainingCost) -> TrainingCost:
        def add(a, b):
            return None if a is None or b is None else a + b

        return TrainingCost(
            add(self.sp_models, other.sp_models),
            add(self.env_steps, other.env_steps),
            add(self.wall_s, other.wall_s),
        )


MISSING_COST = TrainingCost(None, None, None)


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper-style table: a reference entry (in `ENTRIES` order, present or not)
    or another submission with proxy-human results.

    Attributes:
        results: layout -> result with the proxy human (None: not evaluated there).
        costs: layout -> training cost; None for submissions that are not reference entries.
        paper: the seed paper's Table 1 figure (cramped_room), as printed there.
    """

    label: str
    entry: str | None
    results: dict[str, ProxyHumanResult | None]
    costs: dict[str, TrainingCost] | None
    paper: str | None

    @property
    def cost(self) -> TrainingCost | None:
        """The training cost summed over the table's layouts."""
        if self.costs is None:
            return None
        costs = list(self.costs.values())
        return sum(costs[1:], costs[0]) if costs else MISSING_COST


@dataclass(frozen=True)
class PaperTable:
    layouts: tuple[str, ...]
    rows: tuple[PaperRow, ...]
    provenance: Provenance


def paper_table(
    results: Results, layouts: Sequence[str] | None = None, entries_dir: Path = ENTRIES_DIR
) -> PaperTable:
    """Return with the held-out proxy human (mean ± SE) per layout and training cost, for the
    reference entries (rows SP ... BR(H_gamma)), then any other submission with such results
    (floor rows labelled "(floor)")."""
    layouts = resolve_layouts(results, layouts)
    by_entry = {s.entry: s for s in results.ranked if s.entry}
    rows = []
    for entry in ENTRIES.values():
        sub = by_entry.get(entry.key)
        rows.append(
            PaperRow(
                entry.label,
                entry.key,
                {lay: _proxy_human(sub, lay) if sub else None for lay in layouts},
                {lay: training_cost(entries_dir, lay, entry.key) for lay in layouts},
                PAPER_TABLE_1.get(entry.key),
            )
        )
    for sub in results.ranked:
        if sub.entry:
            continue
        found = {lay: _proxy_human(sub, lay) for lay in layouts}
        if any(found.values()):
            label = f"{sub.name} (floor)" if sub.role == FLOOR_ROLE else sub.name
            rows.append(PaperRow(label, None, found, None, None))
    return PaperTable(layouts, tuple(rows), _provenance_of(results, layouts, [PROXY_HUMAN]))


def _proxy_human(sub: StoredSubmission, layout: str) -> ProxyHumanResult | None:
    partners = sorted(
        pid
        for (lay, pid), c in sub.categories.items()
        if lay == layout and c == PROXY_HUMAN and pid.startswith(f"{PROXY_HUMAN}/")
    )
    seats = [sub.cells.get((layout, pid, s)) for pid in partners for s in (0, 1)]
    if not partners or any(x is None for x in seats):
        return None
    returns = np.concatenate(seats)
    mean, se = stats.mean_and_se(returns)
    return ProxyHumanResult(", ".join(partners), float(mean), float(se), len(returns))


def _provenance_of(
    results: Results,
    layouts: Sequence[str],
    categories: Sequence[str],
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
    ci: str = stats.CI_PARTNERS,
) -> Provenance:
    """Provenance of the ranked submissions' results on `layouts` x `categories`."""
    subs = results.ranked
    cells = [
        v
        for s in subs
        for c, v in s.cells.items()
        if c[0] in layouts and s.categories[c[:2]] in categories
    ]
    return Provenance(
        ahtbench_version=results.ahtbench_version,
        partner_set_version=results.partner_set_version,
        episodes=sum(len(v) for v in cells),
        episodes_per_seat=tuple(sorted({len(v) for v in cells})),
        seeds=evaluation_seeds({k for s in subs for k in s.run_seeds if k[0] in layouts}),
        date=max((s.finished for s in subs), default="")[:10],
        sources=results.sources,
        normalizers=tuple(s.name for s in results.normalizers),
        hidden=results.hidden,
        reps=reps,
        random_state=random_state,
        ci=ci,
        floor=results.floor.name if results.floor else "",
    )


_SP_ID = re.compile(r"^sp-s(?P<seed>[0-9]+)/")


def training_cost(entries_dir: Path, layout: str, key: str) -> TrainingCost:
    """Training cost of entry `key` on `layout` from its manifests: its self-play partners
    (``<layout>/population/sp-s<seed>``; counted for every entry that uses them) and itself.
    The SP entry is one self-play agent. Missing manifests give `MISSING_COST`."""
    manifest = _manifest(entries_dir / layout / f"{key}.pt")
    if manifest is None:
        return MISSING_COST
    steps, extra = manifest
    if not ENTRIES[key].is_best_response:
        return TrainingCost(1, steps, _wall(extra))
    cost = TrainingCost(0, steps, _wall(extra))
    partners = extra.get("partners")
    if not isinstance(partners, list):
        return MISSING_COST
    for partner_id in partners:
        match = _SP_ID.match(str(partner_id))
        sp = match and _manifest(entries_dir / layout / "population" / f"sp-s{match['seed']}.pt")
        if not sp:
            return TrainingCost(len(partners), None, None)
        cost += TrainingCost(1, sp[0], _wall(sp[1]))
    return cost


def _wall(extra: dict) -> float | None:
    value = extra.get("wall_time_s")
    return float(value) if isinstance(value, int | float) else None


def _manifest(path: Path) -> tuple[int, dict] | None:
    """(steps, extra) of a checkpoint's manifest, or None if there is none.

    With the weights present the manifest is checked by `nets.read_manifest` (sha256 and all);
    a manifest kept without its weights (a population member) is read as it is.
    """
    json_path = path.with_suffix(".json")
    if path.is_file():
        from ahtbench.nets import CheckpointError, read_manifest  # imports torch

        try:
            manifest = read_manifest(path)
        except CheckpointError:
            return None
        return int(manifest.steps), dict(manifest.extra)
    if json_path.is_file():
        try:
            raw = json.loads(json_path.read_text())
            return int(raw["steps"]), dict(raw.get("extra") or {})
        except (ValueError, KeyError, TypeError):
            return None
    return None


# -- learning curves ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Curve:
    """A learning curve: mean sparse return of finished training episodes over env steps."""

    label: str
    env_steps: np.ndarray
    episode_return: np.ndarray


def learning_curves(
    layouts: Sequence[str], entries_dir: Path = ENTRIES_DIR
) -> dict[str, tuple[Curve, ...]]:
    """layout -> the curves of the reference entries that have one (``<layout>/<key>.csv``)."""
    out = {}
    for layout in layouts:
        curves = []
        for entry in ENTRIES.values():
            path = entries_dir / layout / f"{entry.key}.csv"
            if not path.is_file():
                continue
            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
            try:
                xy = np.array(
                    [(float(r["env_steps"]), float(r["episode_return"])) for r in rows], np.float64
                ).reshape(-1, 2)
            except (KeyError, ValueError):
                continue
            xy = xy[np.isfinite(xy).all(axis=1)]
            if len(xy):
                curves.append(Curve(entry.label, xy[:, 0], xy[:, 1]))
        if curves:
            out[layout] = tuple(curves)
    return out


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


# -- refreshing the bundled leaderboard ---------------------------------------------------------


@dataclass(frozen=True)
class RefreshPlan:
    """Which reference entries `refresh` evaluates and which it skips (files that are missing),
    and the floor agents it evaluates after them (the floor reference needs no file: every
    evaluation adds its runs)."""

    found: tuple[tuple[str, Path], ...]  # (label, agent file)
    missing: tuple[tuple[str, Path], ...] = field(default=())
    floors: tuple[tuple[str, Path], ...] = field(default=())

    @property
    def agents(self) -> tuple[tuple[str, Path], ...]:
        """(label, agent file) of everything evaluated: the found entries, then the floors."""
        return self.found + self.floors


def refresh_plan(entries_dir: Path = ENTRIES_DIR) -> RefreshPlan:
    """The six entries' agent files ``<entries_dir>/<key>.py``, found and missing, and the
    random example agent as a floor row."""
    found, missing = [], []
    for entry in ENTRIES.values():
        path = entries_dir / f"{entry.key}.py"
        (found if path.is_file() else missing).append((entry.label, path))
    floors = ((RANDOM_FLOOR_NAME, RANDOM_AGENT),) if RANDOM_AGENT.is_file() else ()
    return RefreshPlan(tuple(found), tuple(missing), floors)


def refresh(
    plan: RefreshPlan,
    db: Path = BUNDLED_DB,
    layouts: Sequence[str] | None = None,
    episodes: int | None = None,
    workers: int = 1,
    registry: str | None = None,
    references=None,
    progress=None,
    backend: BackendChoice = LOCAL,
) -> list:
    """Evaluate every found entry and floor agent of `plan` into `db` under its label (resuming
    what is stored); every evaluation adds the chef's and the floor reference's runs it lacks.

    Returns:
        the `evaluate.Evaluation` of each entry.

    Raises:
        UserError: no entry file exists.
    """
    from ahtbench import evaluate as ev

    if not plan.found:
        where = plan.missing[0][1].parent if plan.missing else ENTRIES_DIR
        raise UserError(
            f"no reference entry files in {where} (expected {', '.join(ENTRIES)} as <key>.py); "
            "train them with ahtbench train-reference"
        )
    evaluations = []
    for label, path in plan.agents:
        config = ev.EvalConfig(
            path=str(path),
            layouts=tuple(layouts) if layouts else None,
            name=label,
            db=str(db),
            workers=workers,
            backend=backend.name,
            address=backend.address,
            **({"episodes": episodes} if episodes else {}),
            **({"registry": registry} if registry else {}),
        )
        kwargs = {"references": references} if references is not None else {}
        if progress is not None:
            kwargs["progress"] = progress
        evaluations.append(ev.evaluate(config, **kwargs))
    _compact(db)
    return evaluations


def _compact(db: Path) -> None:
    """Fold the write-ahead log into the file and drop free pages, so the bundled file is one
    small file."""
    con = sqlite3.connect(db)
    try:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        con.execute("VACUUM")
    finally:
        con.close()
