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

from __future__ import annotations

import fnmatch
import hashlib
import importlib
import json
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ahtbench import __version__
from ahtbench.errors import UserError
from ahtbench.hashing import sha256_file
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import HORIZON
from ahtbench.overcooked.layouts import LAYOUTS, get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.rollout import validate_actions
from ahtbench.sandbox import Limits, Sandbox
from ahtbench.store import RunKey, RunResult, Store, SubmissionRecord, now
from ahtbench.submission import Submission, SubmissionError, inspect_submission

# 100 episodes per seat. Measured over the 65 held-out partners of partner set 1: the episode
# returns of one (partner, layout, seat) have a median standard deviation of 28 points with the
# bundled behaviour-cloned MLP (9 with the scripted chef), so the 95% CI of a typical (median)
# partner's mean over its 200 episodes is +-4.0 points (+-1.2 with the chef); 50 per seat would
# give +-5.7.
DEFAULT_EPISODES = 100
DEFAULT_SEED = 0
DEFAULT_DB = "results/ahtbench.sqlite"
DEFAULT_PARTNERS_MODULE = "ahtbench.partners"
HELD_OUT = "held-out"
BOOTSTRAP_REPS = 2000
STATS_SEED = 0


@dataclass(frozen=True)
class Reference:
    """A reference entry: trusted code played in-process, whose returns set the normalizers.

    Attributes:
        name: its name in the results store.
        factory: "module:attr" of a callable layout -> Agent.
    """

    name: str
    factory: str

    def make(self, layout: str):
        module, _, attr = self.factory.partition(":")
        return getattr(importlib.import_module(module), attr)(layout)


# The built-in reference, evaluated with the default episodes and seed for every partner that
# has no reference result in the results file yet.
REFERENCES = (Reference("reference:chef", "ahtbench.scripted:ScriptedChef"),)


@dataclass(frozen=True)
class EvalConfig:
    """What `ahtbench evaluate` does; the command line is generated from these fields."""

    path: str = field(metadata={"help": "agent .py file or checkpoint .pt to evaluate"})
    layouts: tuple[str, ...] | None = field(
        default=None,
        metadata={
            "help": "layouts to evaluate on (default: all five, or a checkpoint's own layout)"
        },
    )
    partners: str = field(
        default="*",
        metadata={
            "metavar": "GLOB",
            "help": "only held-out partners whose id matches this glob, e.g. 'chef-slowed-*'",
        },
    )
    episodes: int = field(
        default=DEFAULT_EPISODES,
        metadata={
            "metavar": "N",
            "help": f"episodes per partner, layout and seat (default: {DEFAULT_EPISODES})",
        },
    )
    seed: int = field(
        default=DEFAULT_SEED,
        metadata={
            "metavar": "S",
            "help": "evaluation seed; every run's seed is derived from it and recorded",
        },
    )
    name: str | None = field(
        default=None,
        metadata={
            "metavar": "NAME",
            "help": "name to store the results under (default: the file name without extension)",
        },
    )
    workers: int = field(
        default=1,
        metadata={
            "metavar": "N",
            "help": "processes playing pairs in parallel (each with its own submission process)",
        },
    )
    db: str = field(default=DEFAULT_DB, metadata={"metavar": "PATH", "help": "SQLite results file"})
    json: str | None = field(
        default=None, metadata={"metavar": "PATH", "help": "also write a JSON summary here"}
    )
    registry: str = field(
        default=DEFAULT_PARTNERS_MODULE,
        metadata={"metavar": "MODULE", "help": "Python module of the partner registry"},
    )
    reference: bool = field(
        default=False,
        metadata={
            "help": "store this submission as a reference entry: its returns set normalizers"
        },
    )
    load_timeout: float = field(
        default=Limits.load_s,
        metadata={
            "metavar": "S",
            "help": "seconds the submission may take to import and make its agent for a layout",
        },
    )
    call_timeout: float = field(
        default=Limits.call_s,
        metadata={"metavar": "S", "help": "seconds one reset() or act() call may take"},
    )
    time_budget: float = field(
        default=Limits.total_s,
        metadata={
            "metavar": "S",
            "help": "seconds all of the submission's calls may take together",
        },
    )
    memory_mb: int = field(
        default=Limits.memory_mb,
        metadata={"metavar": "MIB", "help": "address-space limit of the submission process in MiB"},
    )

    @property
    def limits(self) -> Limits:
        return Limits(
            load_s=self.load_timeout,
            call_s=self.call_timeout,
            total_s=self.time_budget,
            memory_mb=self.memory_mb,
        )


# -- partners ----------------------------------------------------------------------------------


class PartnerSet:
    """The partner registry an evaluation draws from, named by module so workers can rebuild it.

    The module provides ``PARTNERS`` (id -> spec with ``id``, ``category``, ``split``,
    ``layout``), ``PARTNER_SET_VERSION`` and ``build(id) -> Agent``, and optionally
    ``fingerprint()`` (a hash of every spec), which `version` includes so that results stored
    against a changed spec are never resumed.
    """

    def __init__(self, module: str = DEFAULT_PARTNERS_MODULE) -> None:
        self.module_name = module
        try:
            self.module = importlib.import_module(module)
        except ImportError as err:
            raise UserError(f"cannot import the partner registry {module!r}: {err}") from None
        self.version = str(self.module.PARTNER_SET_VERSION)
        if callable(getattr(self.module, "fingerprint", None)):
            self.version += f"+{self.module.fingerprint()[:12]}"
        self.specs = dict(self.module.PARTNERS)

    def build(self, partner_id: str):
        return self.module.build(partner_id)

    def held_out(self, layouts: Sequence[str], pattern: str = "*") -> list:
        """Held-out specs on `layouts` whose id matches `pattern`, sorted by layout then id.

        Raises:
            UserError: no held-out partner matches.
        """
        chosen = sorted(
            (
                s
                for s in self.specs.values()
                if s.split == HELD_OUT
                and s.layout in layouts
                and fnmatch.fnmatchcase(s.id, pattern)
            ),
            key=lambda s: (layouts.index(s.layout), s.id),
        )
        if not chosen:
            raise UserError(
                f"no held-out partner on {', '.join(layouts)} matches {pattern!r}; "
                "see `ahtbench partners list --split held-out`"
            )
        return chosen


# -- one pair ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pair:
    """One partner on one layout, both seats: the unit of work (two runs in the store)."""

    partner_id: str
    category: str
    layout: str
    episodes: int
    seed: int

    def runs(self) -> tuple[RunKey, RunKey]:
        return tuple(
            RunKey(self.partner_id, self.category, self.layout, seat, self.seed, self.episodes)
            for seat in (0, 1)
        )


def _hash_seed(*parts: object) -> int:
    digest = hashlib.sha256("/".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:7], "little")


def game_seed(base_seed: int, layout: str) -> int:
    """The recorded seed of every pair on `layout`: a stable 56-bit hash of (seed, layout).

    It fixes the games' initial states and the submission's reset seed. It is the same for every
    partner, so that nothing the submission is given (seeds, first observations) tells it which
    partner it plays with, and all partners are played from the same initial states.
    """
    return _hash_seed(int(base_seed), layout)


def partner_seed(seed: int, partner_id: str) -> int:
    """The partner's reset seed in a pair with game seed `seed` (never shown to the submission)."""
    return _hash_seed(int(seed), partner_id)


@dataclass(frozen=True)
class PairOutcome:
    """Results of one pair; arrays are (2, N): row s holds the games with the agent in seat s.

    Attributes:
        returns: sparse team returns.
        shaped: the agent's shaped returns.
        partner_shaped: the partner's shaped returns.
        started: ISO time the pair started.
        wall_s: seconds it took.
        agent_s: seconds spent inside the agent's calls (sandboxed agents only, else 0).
    """

    returns: np.ndarray
    shaped: np.ndarray
    partner_shaped: np.ndarray
    started: str
    wall_s: float
    agent_s: float

    def run_results(self) -> tuple[RunResult, RunResult]:
        return tuple(
            RunResult(
                self.returns[s],
                self.shaped[s],
                self.partner_shaped[s],
                self.started,
                self.wall_s / 2,
                self.agent_s / 2,
            )
            for s in (0, 1)
        )


def play_pair(
    agent, partner, layout: str, n_games: int, seed: int, partner_seed: int
) -> PairOutcome:
    """Play 2 * n_games games: the agent in seat 0 in the first half, in seat 1 in the second.

    The game seed `seed` fixes the initial states; the agent is reset with a seed derived from
    it, the partner with `partner_seed`. An agent with `send_act`/`receive_act` (a sandboxed one)
    computes while the partner does.
    """
    started, t0 = now(), time.perf_counter()
    n, b = n_games, 2 * n_games
    state = engine.reset(get_layout(layout), b, seed)
    agent_seed = int(np.random.SeedSequence(seed).generate_state(1)[0])
    sandbox = getattr(agent, "sandbox", None)
    agent_s0 = sandbox.time_used if sandbox else 0.0
    agent.reset(b, agent_seed)
    partner.reset(b, partner_seed)
    obs = observe(state)
    mine, theirs = np.empty_like(obs[0]), np.empty_like(obs[0])
    joint = np.empty((b, 2), np.int64)
    returns, shaped = np.zeros(b), np.zeros((b, 2))
    overlap = hasattr(agent, "send_act")
    for _ in range(HORIZON):
        if overlap:
            agent.send_act(obs[0, :n], obs[1, n:])
        else:
            mine[:n], mine[n:] = obs[0, :n], obs[1, n:]
        theirs[:n], theirs[n:] = obs[1, :n], obs[0, n:]
        p = validate_actions(partner.act(theirs), b, "partner")
        a = agent.receive_act() if overlap else validate_actions(agent.act(mine), b, "agent")
        joint[:n, 0], joint[n:, 1] = a[:n], a[n:]
        joint[:n, 1], joint[n:, 0] = p[:n], p[n:]
        state, reward, step_shaped, _ = engine.step(state, joint)
        returns += reward
        shaped += step_shaped
        observe(state, out=obs)
    agent_shaped = np.stack([shaped[:n, 0], shaped[n:, 1]])
    partner_shaped = np.stack([shaped[:n, 1], shaped[n:, 0]])
    return PairOutcome(
        returns=returns.reshape(2, n),
        shaped=agent_shaped,
        partner_shaped=partner_shaped,
        started=started,
        wall_s=time.perf_counter() - t0,
        agent_s=(sandbox.time_used - agent_s0) if sandbox else 0.0,
    )


# -- playing many pairs (in this process or a pool) --------------------------------------------


@dataclass(frozen=True)
class Task:
    """A pair to play and who plays it: a sandboxed submission or a reference (by name, played
    in-process)."""

    pair: Pair
    agent: Submission | Reference
    partners_module: str
    limits: Limits


class _Players:
    """Per-process cache of the sandbox, reference agents and partner registry."""

    def __init__(self) -> None:
        self.sandbox: Sandbox | None = None
        self.partner_sets: dict[str, PartnerSet] = {}

    def agent(self, source: Submission | Reference, layout: str, limits: Limits):
        if isinstance(source, Reference):
            return source.make(layout)
        if self.sandbox is None or self.sandbox.submission != source:
            self.close()
            self.sandbox = Sandbox(source, limits)
        return self.sandbox.agent(layout)

    def partner(self, module: str, partner_id: str):
        if module not in self.partner_sets:
            self.partner_sets[module] = PartnerSet(module)
        partner = self.partner_sets[module].build(partner_id)
        _single_threaded_torch()
        return partner

    def play(self, task: Task) -> PairOutcome:
        pair = task.pair
        agent = self.agent(task.agent, pair.layout, task.limits)
        partner = self.partner(task.partners_module, pair.partner_id)
        return play_pair(
            agent,
            partner,
            pair.layout,
            pair.episodes,
            pair.seed,
            partner_seed(pair.seed, pair.partner_id),
        )

    def close(self) -> None:
        if self.sandbox is not None:
            self.sandbox.close()
            self.sandbox = None


def _single_threaded_torch() -> None:
    """Partners run beside the submission process on small batches, where a second math thread
    only contends for the cores (on 2 cores it makes a small MLP several times slower)."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() > 1:
        torch.set_num_threads(1)


_WORKER_PLAYERS: _Players | None = None


def _worker_init() -> None:
    global _WORKER_PLAYERS
    from multiprocessing import util

    _WORKER_PLAYERS = _Players()
    util.Finalize(None, _WORKER_PLAYERS.close, exitpriority=10)


def _worker_play(task: Task) -> PairOutcome:
    return _WORKER_PLAYERS.play(task)


def play_tasks(
    tasks: Sequence[Task], workers: int = 1, players: _Players | None = None
) -> Iterator[tuple[Task, PairOutcome | SubmissionError]]:
    """Play tasks, yielding (task, outcome) as each finishes; a SubmissionError is yielded in
    place of an outcome, after which no new task starts (those already running still finish)."""
    if workers <= 1:
        own = players is None
        players = players or _Players()
        try:
            for task in tasks:
                try:
                    yield task, players.play(task)
                except SubmissionError as err:
                    yield task, err
                    return
        finally:
            if own:
                players.close()
        return
    if not tasks:
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init) as pool:
        queue = list(reversed(tasks))
        running = {}
        failed = False
        while queue or running:
            while queue and not failed and len(running) < 2 * workers:
                task = queue.pop()
                running[pool.submit(_worker_play, task)] = task
            if not running:
                break
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=lambda f: tasks.index(running[f])):
                task = running.pop(future)
                try:
                    yield task, future.result()
                except SubmissionError as err:
                    failed = True
                    yield task, err


# -- the evaluation ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Progress:
    """Callbacks for a progress display: start(total runs), advance(runs, episodes), note(text)."""

    start: Callable[[int], None] = lambda total: None
    advance: Callable[[int, int], None] = lambda runs, episodes: None
    note: Callable[[str], None] = lambda text: None


def resolve_layouts(requested: Iterable[str] | None, submission: Submission) -> tuple[str, ...]:
    """Canonical layout names to evaluate on (classic layouts only: partners exist for those)."""
    if not requested:
        return submission.layouts or tuple(LAYOUTS)
    names = []
    for name in requested:
        layout = get_layout(name)
        if layout.name not in LAYOUTS:
            raise UserError(
                f"layout {name!r} has no partners; held-out partners exist for {', '.join(LAYOUTS)}"
            )
        if layout.name not in names:
            names.append(layout.name)
    if submission.layouts and set(names) - set(submission.layouts):
        raise UserError(
            f"{submission.describe()} plays only {', '.join(submission.layouts)}; "
            "drop the other --layouts"
        )
    return tuple(names)


@dataclass
class Evaluation:
    """What `evaluate` did: the store rows and summary of one submission's evaluation."""

    config: EvalConfig
    submission: Submission
    submission_id: int
    record: SubmissionRecord
    partner_set_version: str
    layouts: tuple[str, ...]
    pairs: list[Pair]
    skipped: int
    summary: dict


def evaluate(
    config: EvalConfig,
    partner_set: PartnerSet | None = None,
    references: Sequence[Reference] = REFERENCES,
    progress: Progress = Progress(),
) -> Evaluation:
    """Evaluate a submission against the held-out partners and store every episode.

    Args:
        config: what to evaluate and how.
        partner_set: the registry (default: the module named by config.registry).
        references: reference entries played (once per results file) for partners that have no
            reference result yet.
        progress: display callbacks.

    Raises:
        SubmissionError: the submission failed; runs finished before are kept.
        UserError: bad options (layouts, partner glob, episodes, results file).
    """
    if config.episodes < 1:
        raise UserError(f"--episodes must be at least 1, got {config.episodes}")
    if config.workers < 1:
        raise UserError(f"--workers must be at least 1, got {config.workers}")
    submission = inspect_submission(config.path)
    layouts = resolve_layouts(config.layouts, submission)
    partner_set = partner_set or PartnerSet(config.registry)
    specs = partner_set.held_out(layouts, config.partners)
    for spec in specs:  # a partner that cannot be built (a missing asset) fails before any run
        partner_set.build(spec.id)
    pairs = [
        Pair(s.id, str(s.category), s.layout, config.episodes, game_seed(config.seed, s.layout))
        for s in specs
    ]

    players = _Players()
    try:
        progress.note(f"loading {submission.describe()}")
        # Load every layout up front: a broken submission fails before any run, and the files
        # it opens while loading (checkpoints, helper modules) become part of its fingerprint.
        sandbox = Sandbox(submission, config.limits)
        players.sandbox = sandbox
        for layout in layouts:
            sandbox.load(layout)
        inputs = {p: sha256_file(p) for p in sorted(sandbox.inputs) if Path(p).is_file()}
        inputs.pop(str(submission.path), None)
        record = SubmissionRecord(
            name=config.name or submission.default_name,
            kind=submission.kind,
            path=str(submission.path),
            sha256=submission.sha256,
            inputs=inputs,
            ahtbench_version=__version__,
            partner_set_version=partner_set.version,
            is_reference=config.reference,
        )
        with Store(config.db) as store:
            sub_id = store.submission_id(record)
            done = store.finished(sub_id)
            todo = [p for p in pairs if not set(p.runs()) <= done]
            tasks = [Task(p, submission, partner_set.module_name, config.limits) for p in todo]
            tasks += _reference_tasks(store, partner_set, specs, references)
            if config.workers > 1:
                players.close()
            progress.start(2 * len(tasks))
            _run_tasks(store, tasks, config, players, partner_set, sub_id, progress)
            summary = summarize(store, sub_id, pairs, partner_set.version, references)
            summary["seed"] = config.seed
    finally:
        players.close()
    evaluation = Evaluation(
        config,
        submission,
        sub_id,
        record,
        partner_set.version,
        layouts,
        pairs,
        len(pairs) - len(todo),
        summary,
    )
    if config.json:
        Path(config.json).parent.mkdir(parents=True, exist_ok=True)
        Path(config.json).write_text(json.dumps(summary, indent=2) + "\n")
    return evaluation


def _run_tasks(
    store: Store,
    tasks: list[Task],
    config: EvalConfig,
    players: _Players,
    partner_set: PartnerSet,
    sub_id: int,
    progress: Progress,
) -> None:
    ids: dict[str, int] = {}
    total_agent_s = 0.0
    for task, outcome in play_tasks(tasks, config.workers, players):
        if isinstance(task.agent, Reference):
            if task.agent.name not in ids:
                ids[task.agent.name] = store.submission_id(
                    _reference_record(task.agent, partner_set.version)
                )
            target = ids[task.agent.name]
        else:
            target = sub_id
        if isinstance(outcome, SubmissionError):
            for key in task.pair.runs():
                store.record_failure(target, key, str(outcome), now(), 0.0)
            n_done = len(store.finished(sub_id))
            raise SubmissionError(
                f"{outcome}; {n_done} finished runs are kept in {config.db}, rerun to resume"
            )
        store.record_runs(target, list(zip(task.pair.runs(), outcome.run_results(), strict=True)))
        total_agent_s += outcome.agent_s
        progress.advance(2, 2 * task.pair.episodes)
        if total_agent_s > config.limits.total_s:
            raise SubmissionError(
                f"submission {Path(config.path).name}: used up its total time budget of "
                f"{config.limits.total_s:g} s (all workers together)"
            )


def _reference_record(reference: Reference, partner_set_version: str) -> SubmissionRecord:
    module = importlib.import_module(reference.factory.partition(":")[0])
    path = str(Path(module.__file__).resolve())
    return SubmissionRecord(
        name=reference.name,
        kind="reference",
        path=reference.factory,
        sha256=sha256_file(path),
        inputs={},
        ahtbench_version=__version__,
        partner_set_version=partner_set_version,
        is_reference=True,
    )


def _reference_tasks(
    store: Store, partner_set: PartnerSet, specs: list, references: Sequence[Reference]
) -> list[Task]:
    """Reference tasks for every (partner, layout) that has no reference result yet."""
    have = _reference_returns(store, partner_set.version, references)
    tasks = []
    for reference in references:
        for s in specs:
            if (s.id, s.layout) in have:
                continue
            pair = Pair(
                s.id,
                str(s.category),
                s.layout,
                DEFAULT_EPISODES,
                game_seed(DEFAULT_SEED, s.layout),
            )
            tasks.append(Task(pair, reference, partner_set.module_name, Limits()))
    return tasks


def _reference_returns(
    store: Store, partner_set_version: str, references: Sequence[Reference] = REFERENCES
) -> dict[tuple[str, str], float]:
    """(partner id, layout) -> best mean return of any reference entry (seats pooled).

    Reference entries are the built-in `references` as their code is now (results of an older
    version of their code are ignored) and any submission evaluated with ``--reference``.
    """
    current = {r.name: _reference_record(r, partner_set_version).fingerprint for r in references}
    rows = store.db.execute(
        "SELECT r.partner_id, r.layout, s.kind, s.name, s.fingerprint, AVG(e.return), "
        "COUNT(DISTINCT r.seat) FROM episodes e JOIN runs r ON e.run_id = r.id "
        "JOIN submissions s ON r.submission_id = s.id WHERE s.is_reference = 1 "
        "AND r.status = 'done' AND s.partner_set_version = ? AND s.ahtbench_version = ? "
        "GROUP BY r.partner_id, r.layout, r.submission_id",
        (partner_set_version, __version__),
    )
    best: dict[tuple[str, str], float] = {}
    for partner_id, layout, kind, name, fingerprint, mean, seats in rows:
        if seats < 2 or (kind == "reference" and current.get(name) != fingerprint):
            continue
        key = (partner_id, layout)
        best[key] = max(best.get(key, -np.inf), mean)
    return best


# -- the summary -------------------------------------------------------------------------------


def summarize(
    store: Store,
    submission_id: int,
    pairs: Sequence[Pair],
    partner_set_version: str,
    references: Sequence[Reference] = REFERENCES,
    reps: int = BOOTSTRAP_REPS,
    random_state: int = STATS_SEED,
) -> dict:
    """The JSON-ready summary of a submission's results on `pairs`: a function of the store.

    Returns:
        dict with "cells" (one per partner, layout, seat: mean, se, 95% bootstrap CI), "tasks"
        (one per partner and layout: mean return, reference return, normalized score), and
        "overall", "categories", "layouts" (mean return, normalized mean, IQM, each with a 95%
        stratified bootstrap CI), plus provenance.
    """
    from ahtbench import stats

    df = store.episodes([submission_id])
    keys = {(p.partner_id, p.layout, p.seed, p.episodes) for p in pairs}
    df = df[[k in keys for k in zip(df.partner_id, df.layout, df.seed, df.episodes, strict=True)]]
    order = sorted(pairs, key=lambda p: (p.layout, p.partner_id))
    index = {(p.partner_id, p.layout): t for t, p in enumerate(order)}
    n = pairs[0].episodes
    returns = np.zeros((len(order), 2, n))
    counts = np.zeros((len(order), 2), np.int64)
    for (partner_id, layout, seat), group in df.groupby(["partner_id", "layout", "seat"]):
        t = index[(partner_id, layout)]
        returns[t, seat] = group.sort_values("episode")["return"].to_numpy()
        counts[t, seat] = len(group)
    if (counts != n).any():
        raise RuntimeError("the store lacks finished runs for some pairs of this evaluation")
    refs = _reference_returns(store, partner_set_version, references)
    normalizers = np.array([refs.get((p.partner_id, p.layout), np.nan) for p in order])
    boot = stats.bootstrap_cell_means(returns, reps, random_state)
    cells = stats.cell_stats(returns, boot)
    groups = {"all": range(len(order))}
    categories = sorted({p.category for p in order})
    layouts = list(dict.fromkeys(p.layout for p in sorted(order, key=_layout_rank)))
    groups |= {
        f"category:{c}": [t for t, p in enumerate(order) if p.category == c] for c in categories
    }
    groups |= {
        f"layout:{lay}": [t for t, p in enumerate(order) if p.layout == lay] for lay in layouts
    }
    groups |= {
        f"cell:{c}|{lay}": [t for t, p in enumerate(order) if p.category == c and p.layout == lay]
        for c in categories
        for lay in layouts
    }
    groups = {k: v for k, v in groups.items() if len(v)}
    agg = stats.group_stats(returns, normalizers, boot, groups)
    task_means = returns.mean(axis=(1, 2))
    scores = stats.normalized_scores(task_means, normalizers)

    def clean(x):
        return None if x is None or (isinstance(x, float) and not np.isfinite(x)) else x

    def group_dict(g):
        return {
            k: (clean(v) if not isinstance(v, tuple) else [clean(u) for u in v])
            for k, v in asdict(g).items()
        }

    sub = store.submissions().set_index("id").loc[submission_id]
    return {
        "submission": {
            "id": int(submission_id),
            "name": sub["name"],
            "kind": sub["kind"],
            "path": sub["path"],
            "sha256": sub["sha256"],
            "fingerprint": sub["fingerprint"],
        },
        "ahtbench_version": __version__,
        "partner_set_version": partner_set_version,
        "episodes_per_seat": n,
        "layouts": layouts,
        "normalizer": "best mean return (both seats) of any reference entry with the partner "
        "on the layout; normalized score = min(mean return / normalizer, 1)",
        "overall": group_dict(agg["all"]),
        "categories": {c: group_dict(agg[f"category:{c}"]) for c in categories},
        "by_layout": {lay: group_dict(agg[f"layout:{lay}"]) for lay in layouts},
        "by_category_layout": {
            k[5:]: group_dict(v) for k, v in agg.items() if k.startswith("cell:")
        },
        "tasks": [
            {
                "partner_id": p.partner_id,
                "category": p.category,
                "layout": p.layout,
                "seed": p.seed,
                "mean_return": float(task_means[t]),
                "reference_return": clean(float(normalizers[t])),
                "normalized": clean(float(scores[t])),
            }
            for t, p in enumerate(order)
        ],
        "cells": [
            {
                "partner_id": p.partner_id,
                "category": p.category,
                "layout": p.layout,
                "seat": s,
                "seed": p.seed,
                "episodes": n,
                "mean": float(cells.mean[t, s]),
                "se": float(cells.se[t, s]),
                "ci": [float(cells.ci[t, s, 0]), float(cells.ci[t, s, 1])],
            }
            for t, p in enumerate(order)
            for s in (0, 1)
        ],
    }


def _layout_rank(pair: Pair) -> int:
    names = list(LAYOUTS)
    return names.index(pair.layout) if pair.layout in names else len(names)
