"""Results files as the leaderboard sees them: merged, filtered to one version, each
submission with its role (reference entry, floor row, normalizer, submission) and its episodes."""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ahtbench.errors import UserError
from ahtbench.evaluate import DEFAULT_DB
from ahtbench.evaluate.references import FLOOR, NORMALIZER_DIGITS
from ahtbench.evaluate.train_fit import TRAIN_FIT_KIND, train_fit_name
from ahtbench.hashing import sha256_file
from ahtbench.overcooked.layouts import ALIASES, LAYOUTS
from ahtbench.partners import REPO_ROOT, Category
from ahtbench.store import Store
from ahtbench.train.entries import ENTRIES, TRAINING_SEEDS
from ahtbench.web.records import HUMAN_CATEGORIES, HUMAN_CATEGORY

BUNDLED_DIR = REPO_ROOT / "leaderboard"
BUNDLED_DB = BUNDLED_DIR / "results.sqlite"
USER_DB = Path(DEFAULT_DB)  # the evaluator's default, relative to the working directory
ENTRIES_DIR = REPO_ROOT / "agents" / "reference"
# The random example agent: a floor row wherever it is stored (matched by its file's sha256).
RANDOM_AGENT = REPO_ROOT / "agents" / "examples" / "random_agent.py"
RANDOM_FLOOR_NAME = "random"

REFERENCE = "reference"
SUBMISSION = "submission"
NORMALIZER = "normalizer"
FLOOR_ROLE = "floor"
SEED_ROLE = "seed"  # a reference entry's training seed k >= 1: in the paper table, never ranked

LAYOUTS_ORDER = {name: i for i, name in enumerate(LAYOUTS)}


def layout_order(name: str) -> tuple[int, str]:
    """Sort key of a layout: the classic five in their order, then custom kitchens by name."""
    return LAYOUTS_ORDER.get(name, len(LAYOUTS)), name


Cell = tuple[str, str, int]  # (layout, partner id, seat)
TaskKey = tuple[str, str]  # (layout, partner id)


# -- loading ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StoredSubmission:
    """One shown submission and its finished episodes.

    Attributes:
        uid: "<file index>:<submission id>", unique over the merged files.
        name: its name in the store.
        role: REFERENCE (a reference entry: its training seed 0), SEED_ROLE (its training
            seed k >= 1, ``<label> seed <k>`` from ``<key>.py --agent-seed k``), FLOOR_ROLE
            (the floor reference or the random example agent), SUBMISSION or NORMALIZER.
        kind: python, checkpoint or reference.
        fingerprint: sha256 over the agent and the files it loaded.
        entry: the reference entry's key (``sp``, ``br8``, ...) or None.
        training_seed: the entry's training seed (0 for the ranked one), or None.
        cells: (layout, partner id, seat) -> (N,) float64 episode returns, every finished run
            pooled in store order.
        categories: (layout, partner id) -> partner category.
        run_seeds: (layout, seed) of every finished run.
        finished: ISO time of its newest finished run.
        human: (G,) float64 returns of its complete 400-step games with people (`ahtbench
            serve`, partner ``human:<study>``, all studies and files pooled); kept out of every
            score.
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
    human: np.ndarray = field(default_factory=lambda: np.zeros(0))
    training_seed: int | None = None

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
    train_fit: dict[tuple[str, int, str], dict[str, np.ndarray]] = field(default_factory=dict)
    """(entry, training seed, layout) -> training partner run label -> both seats' returns
    (`evaluate.train_fit`; the newest stored evaluation of that checkpoint)"""

    @property
    def normalizers(self) -> tuple[StoredSubmission, ...]:
        return tuple(s for s in self.submissions if s.role == NORMALIZER)

    @property
    def floor(self) -> StoredSubmission | None:
        """The floor reference (the always-stay agent), if the results have it."""
        return next((s for s in self.submissions if s.name == FLOOR.name), None)

    @property
    def ranked(self) -> tuple[StoredSubmission, ...]:
        """Everything a ranking shows: all but the normalizers and the entries' other seeds."""
        return tuple(s for s in self.submissions if s.role not in (NORMALIZER, SEED_ROLE))

    def training_seeds(self, entry: str) -> dict[int, StoredSubmission]:
        """Training seed -> the stored submission of reference entry `entry` (seed 0 is the
        ranked entry; the others are SEED_ROLE rows)."""
        return {
            s.training_seed: s
            for s in self.submissions
            if s.entry == entry and s.role in (REFERENCE, SEED_ROLE)
        }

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
            for task in s.tasks(self.stored_layouts(), self.categories()):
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
            for task in floor.tasks(self.stored_layouts(), self.categories())
        }

    def layouts(self) -> tuple[str, ...]:
        """Layouts with results of ranked rows, in `layout_order`."""
        have = {cell[0] for s in self.ranked for cell in s.cells}
        return tuple(sorted(have, key=layout_order))

    def stored_layouts(self) -> tuple[str, ...]:
        """Layouts with results of any shown submission (normalizers too), in `layout_order`."""
        have = {cell[0] for s in self.submissions for cell in s.cells}
        return tuple(sorted(have, key=layout_order))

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


def load_results(
    paths: Sequence[str | Path],
    versions: tuple[str, str] | None = None,
    layout: str | None = None,
) -> Results:
    """Read and merge results files (see the module docstring for what is shown).

    Args:
        paths: results files, merged in this order.
        versions: the (ahtbench version, partner-set version) to show when the files have it
            (default: `current_versions()`); otherwise the pair with the most submissions
            (ties: the newest) is shown.
        layout: a custom kitchen's name: show the versions of the submissions played on it
            (each custom kitchen has its own partner set, never mixed with the classic one).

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
    train_fit = _train_fit(subs, eps)
    fit_uids = set(subs.loc[subs["kind"] == TRAIN_FIT_KIND, "uid"])
    subs = subs[~subs["uid"].isin(fit_uids)]
    eps, runs = eps[~eps["uid"].isin(fit_uids)], runs[~runs["uid"].isin(fit_uids)]
    # Games with people are no partner task: they get their own column, never a score. They
    # join the shown row of the same agent (name, fingerprint, versions) in whichever file they
    # are, so games stored beside the bundled file show on the bundled entries.
    key = ["name", "fingerprint", "ahtbench_version", "partner_set_version"]
    agent_of = {uid: k for uid, *k in subs[["uid", *key]].itertuples(index=False)}
    human_eps = eps[eps["category"] == HUMAN_CATEGORY]
    human: dict[tuple, list[float]] = {}
    for uid, ret in human_eps[["uid", "return"]].itertuples(index=False):
        human.setdefault(tuple(agent_of[uid]), []).append(float(ret))
    eps = eps[~eps["category"].isin(HUMAN_CATEGORIES)]
    runs = runs[~runs["category"].isin(HUMAN_CATEGORIES)]
    subs = subs[subs["uid"].isin(set(eps["uid"]))]
    if subs.empty:
        raise UserError(
            f"{', '.join(sources)} holds no finished runs yet; evaluate an agent first "
            "(ahtbench evaluate agents/examples/random_agent.py --db PATH)"
        )
    total = len(subs)
    subs = subs.drop_duplicates(key, keep="first")
    subs = subs.sort_values(["created", "source", "id"])
    if layout is not None:
        on_it = subs["uid"].isin(set(eps.loc[eps["layout"] == layout, "uid"]))
        if not on_it.any():
            raise UserError(
                f"no results on {layout} in {', '.join(sources)}; evaluate an agent on it first "
                "(ahtbench evaluate AGENT --layouts FILE)"
            )
        subs = subs[on_it]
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
        entry, training_seed = _entry_of(row.name, row.path)
        if row.name == FLOOR.name:
            role = FLOOR_ROLE
        elif row.is_reference:
            role = NORMALIZER
        elif entry:
            role = REFERENCE if training_seed == 0 else SEED_ROLE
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
                human=np.array(human.get(tuple(agent_of[row.uid]), []), np.float64),
                training_seed=training_seed,
            )
        )
    return Results(tuple(submissions), *versions, sources, total - len(submissions), train_fit)


def _train_fit(subs, eps) -> dict[tuple[str, int, str], dict[str, np.ndarray]]:
    """The stored train-fit runs (see `Results.train_fit`): of each entry seed's checkpoint on
    a layout, the newest evaluation."""
    out: dict[tuple[str, int, str], dict[str, np.ndarray]] = {}
    fit = subs[subs["kind"] == TRAIN_FIT_KIND].sort_values(["created", "source", "id"])
    by_name = {}
    for entry in ENTRIES.values():
        for k in TRAINING_SEEDS:
            by_name[train_fit_name(entry, k)] = (entry.key, k)
    for uid, name in fit[["uid", "name"]].itertuples(index=False):
        if name not in by_name:
            continue
        key, k = by_name[name]
        for (layout, label), group in eps[eps["uid"] == uid].groupby(["layout", "partner_id"]):
            out.setdefault((key, k, layout), {})[label] = group["return"].to_numpy(np.float64)
    return out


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


def _entry_of(name: str, path: str) -> tuple[str | None, int | None]:
    """(key, training seed) of the reference entry this submission is (stored under
    `Entry.seed_label`, evaluated from the entry's one agent file, or from
    ``<key>-seed<k>.py`` in results stored before an entry was one file), or (None, None)."""
    for entry in ENTRIES.values():
        for k in TRAINING_SEEDS:
            files = {entry.agent_file(0), entry.agent_file(k)}
            if name == entry.seed_label(k) and Path(path).name in files:
                return entry.key, k
    return None, None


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
        key = kitchen_key(name)
        if key not in LAYOUTS and key not in have:
            raise UserError(
                f"unknown layout {name!r}: available: {', '.join(LAYOUTS)} (or a path to a "
                "grid file)"
            )
        if key not in have:
            raise UserError(
                f"no results on {key} in {', '.join(results.sources)}; layouts with results: "
                f"{', '.join(have)}"
            )
        names.append(key)
    return tuple(sorted(set(names), key=layout_order))


def kitchen_key(name: str) -> str:
    """A layout's name as stored: a classic name (aliases allowed), a custom kitchen's name, or
    a grid file's kitchen name (``<stem>_<hash8>``, `ahtbench.kitchens.registry`)."""
    key = ALIASES.get(name, name)
    if key in LAYOUTS or not Path(name).is_file():
        return key
    from ahtbench.kitchens.registry import kitchen_name
    from ahtbench.overcooked.layouts import load_layout_file

    layout = load_layout_file(name)
    return kitchen_name(layout.name, layout.rows)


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
