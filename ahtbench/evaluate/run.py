"""`evaluate`: plan the pairs a submission lacks, play them, store them, summarize."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from ahtbench import __version__
from ahtbench.backends import LOCAL, BackendChoice
from ahtbench.backends.files import FileBundle
from ahtbench.errors import UserError
from ahtbench.evaluate.claims import SharedReferences
from ahtbench.evaluate.config import (
    DEFAULT_EPISODES,
    DEFAULT_PARTNERS_MODULE,
    DEFAULT_SEED,
    EvalConfig,
    default_workers,
)
from ahtbench.evaluate.layout_batch import TimeSplit
from ahtbench.evaluate.pairs import Pair, game_seed
from ahtbench.evaluate.partner_set import PartnerSet
from ahtbench.evaluate.references import (
    REFERENCES,
    Reference,
    _reference_record,
    _reference_returns,
    floor_returns,
    with_floor,
)
from ahtbench.evaluate.shipped import import_shipped
from ahtbench.evaluate.summary import summarize
from ahtbench.evaluate.workers import (
    Task,
    WarmPool,
    _Players,
    longest_first,
    play_tasks,
    submission_files,
)
from ahtbench.hashing import sha256_file
from ahtbench.kitchens import partner_set as kitchen_partners
from ahtbench.kitchens import registry as kitchens
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.sandbox import Limits, Sandbox
from ahtbench.sandbox.isolation import resolve as resolve_isolation
from ahtbench.store import Store, StoreError, SubmissionRecord, now
from ahtbench.submission import Submission, SubmissionError, inspect_submission


@dataclass(frozen=True)
class Progress:
    """Callbacks for a progress display: start(total runs), advance(runs, episodes), note(text),
    warn(one line; default: printed to stderr), say(a line to keep, e.g. how long training
    takes; default: printed to stderr)."""

    start: Callable[[int], None] = lambda total: None
    advance: Callable[[int, int], None] = lambda runs, episodes: None
    note: Callable[[str], None] = lambda text: None
    warn: Callable[[str], None] = lambda text: print(f"warning: {text}", file=sys.stderr)
    say: Callable[[str], None] = lambda text: print(text, file=sys.stderr)


def resolve_layouts(requested: Iterable[str] | None, submission: Submission) -> tuple[str, ...]:
    """Canonical layout names to evaluate on: classic layouts, or one custom kitchen (a grid
    file, checked playable and registered under ``<stem>_<hash8>``, `ahtbench.kitchens`)."""
    if not requested:
        return submission.layouts or tuple(LAYOUTS)
    names = [layout.name for layout in kitchens.resolve_all(requested)]
    custom = [n for n in names if kitchens.is_custom(n)]
    if custom and len(names) > 1:
        raise UserError(
            f"evaluate a custom kitchen on its own: its partner set is built for it alone "
            f"(got {', '.join(names)}); run one command per custom kitchen"
        )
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
    workers: int = 1
    split: TimeSplit = field(default_factory=TimeSplit)
    #: the limits the submission's sandbox could not hold here, in words (`Sandbox.unenforced`)
    unenforced: tuple[str, ...] = ()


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
    if config.workers is not None and config.workers < 1:
        raise UserError(f"--workers must be at least 1, got {config.workers}")
    backend = BackendChoice(config.backend, config.address)
    submission = inspect_submission(config.path, config.agent_seed)
    layouts = resolve_layouts(config.layouts, submission)
    isolation, warning = resolve_isolation(config.isolation)  # auto: bwrap, else process
    if warning:
        progress.warn(warning)
    config = replace(config, isolation=isolation)
    custom = partner_set is None and config.registry == DEFAULT_PARTNERS_MODULE
    custom = custom and kitchens.is_custom(layouts[0])  # then its own set, built for it
    if not custom:  # a bad --partners glob is refused before the sandbox starts
        partner_set = partner_set or PartnerSet(config.registry)
        specs = partner_set.held_out(layouts, config.partners)
    players = _Players()
    warm: WarmPool | None = None
    try:
        progress.note(f"loading {submission.describe()}")
        # Load every layout up front: a broken submission fails before any run, and the files
        # it opens while loading (checkpoints, helper modules) become part of its fingerprint.
        sandbox = Sandbox(submission, config.limits)
        players.sandbox = sandbox
        unenforced = tuple(sandbox.unenforced)  # said in the isolation line and the summary
        sandbox.prefetch(*layouts)  # the submission loads while the partners are checked
        if custom:
            kitchen = layouts[0]
            # a submission that cannot play the kitchen fails before minutes of partner training
            sandbox.load(kitchen)
            partner_set = PartnerSet(
                kitchen_partners.prepare(
                    kitchen,
                    config.partner_budget,
                    train=not config.no_train,
                    say=progress.say,
                    progress=lambda row: progress.note(
                        f"training self-play partners: {row['env_steps']:,} env steps"
                    ),
                )
            )
            specs = partner_set.held_out(layouts, config.partners)
        pairs = [
            Pair(s.id, str(s.category), s.layout, config.episodes, game_seed(config.seed, s.layout))
            for s in specs
        ]
        sandboxed = config.isolation != "none"  # the submission computes beside its worker
        planned = config.workers or default_workers(len(layouts), sandboxed)
        if backend.is_local and planned > 1:
            likely_todo = _likely_todo(config, submission, partner_set.version, pairs)
            if len({p.layout for p in likely_todo}) > 1:  # else this process plays alone
                warm = WarmPool(
                    planned - 1,
                    submission,
                    sorted({p.layout for p in likely_todo}),
                    config.limits,
                    partner_set.module_name,
                    [p.partner_id for p in likely_todo],
                )
        for spec in specs:  # a partner that cannot be built (a missing asset) fails before any run
            partner_set.build(spec.id)
        for layout in layouts:
            sandbox.load(layout)
        inputs = {p: sha256_file(p) for p in sorted(sandbox.inputs) if Path(p).is_file()}
        inputs.pop(str(submission.path), None)
        # read now, while the files are as loaded; remote workers play from this copy
        files = None if backend.is_local else FileBundle.of(submission_files(submission, inputs))
        record = SubmissionRecord(
            name=config.name or submission.default_name,
            kind=submission.kind,
            path=str(submission.path),
            sha256=submission.sha256,
            inputs=inputs,
            agent_seed=submission.agent_seed,
            ahtbench_version=__version__,
            partner_set_version=partner_set.version,
            is_reference=config.reference,
        )
        with Store(config.db) as store:
            sub_id = store.submission_id(record)
            done = store.finished(sub_id)
            todo = [p for p in pairs if not set(p.runs()) <= done]
            tasks = longest_first(
                [
                    Task(batch, submission, partner_set.module_name, config.limits)
                    for batch in by_layout(todo)
                ]
            )
            # Reference pairs go first: concurrent evaluations of this file wait for them.
            shared = SharedReferences(store, partner_set.version, progress.note)
            tasks = shared.claim(_reference_tasks(store, partner_set, specs, references)) + tasks
            # references play in their worker's process: one per core while they are left
            sandboxed = sandboxed and not any(isinstance(t.agent, Reference) for t in tasks)
            workers = planned if warm else config.workers or default_workers(len(tasks), sandboxed)
            if not backend.is_local:  # locally this process plays too (`play_tasks`)
                players.close()
            progress.start(sum(t.runs for t in tasks))

            def run(batch: list[Task]):
                return _run_tasks(
                    store,
                    batch,
                    config,
                    workers,
                    players,
                    partner_set,
                    sub_id,
                    progress,
                    backend,
                    files,
                    warm,
                )

            try:
                split = run(tasks)
                while more := shared.wait():  # reference pairs whose claimant died: ours now
                    split.add(run(more))
            except KeyboardInterrupt:
                kept = len(store.finished(sub_id))
                raise KeyboardInterrupt(
                    f"{kept} finished runs are kept in {config.db}, rerun to resume"
                ) from None
            summary = summarize(store, sub_id, pairs, partner_set.version, references, ci=config.ci)
            summary["seed"] = config.seed
            summary["notes"] = [
                kitchen_partners.NO_HUMAN_PROXY.format(kitchen=lay)
                for lay in layouts
                if kitchens.is_custom(lay)
            ]
            summary["isolation"] = config.isolation
            summary["unenforced_limits"] = list(unenforced)
    finally:
        if warm is not None:
            warm.close()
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
        workers,
        split,
        unenforced,
    )
    if config.json:
        Path(config.json).parent.mkdir(parents=True, exist_ok=True)
        Path(config.json).write_text(json.dumps(summary, indent=2) + "\n")
    return evaluation


def _likely_todo(
    config: EvalConfig, submission: Submission, partner_set_version: str, pairs: list[Pair]
) -> list[Pair]:
    """The pairs a rerun of the same agent file will likely still play (all of them in a new
    results file), guessed before the submission has loaded: only to decide whether worker
    processes are worth starting early (`WarmPool`)."""
    if not Path(config.db).is_file():
        return pairs
    try:
        with Store(config.db, readonly=True) as store:
            done = store.finished_before(
                config.name or submission.default_name,
                submission.sha256,
                __version__,
                partner_set_version,
            )
    except StoreError:  # the real open, later, says what is wrong
        return pairs
    return [p for p in pairs if not set(p.runs()) <= done]


def _run_tasks(
    store: Store,
    tasks: list[Task],
    config: EvalConfig,
    workers: int,
    players: _Players,
    partner_set: PartnerSet,
    sub_id: int,
    progress: Progress,
    backend: BackendChoice = LOCAL,
    files: FileBundle | None = None,
    warm: WarmPool | None = None,
) -> TimeSplit:
    """Play the tasks, committing each layout's runs in one transaction as its batch finishes.

    Returns:
        Where the time went, summed over the tasks.
    """
    ids: dict[str, int] = {}
    total_agent_s = 0.0
    split = TimeSplit()
    for task, outcome in play_tasks(tasks, workers, players, backend, files, warm):
        if isinstance(task.agent, Reference):
            if task.agent.name not in ids:
                ids[task.agent.name] = store.submission_id(
                    _reference_record(task.agent, partner_set.version)
                )
            target = ids[task.agent.name]
        else:
            target = sub_id
        if isinstance(outcome, SubmissionError):
            for pair in task.pairs:
                for key in pair.runs():
                    store.record_failure(target, key, str(outcome), now(), 0.0)
            n_done = len(store.finished(sub_id))
            raise SubmissionError(
                f"{outcome}; {n_done} finished runs are kept in {config.db}, rerun to resume"
            )
        t = time.perf_counter()
        store.record_runs(
            target,
            [
                run
                for pair, result in zip(task.pairs, outcome.pairs, strict=True)
                for run in zip(pair.runs(), result.run_results(), strict=True)
            ],
        )
        outcome.split.store += time.perf_counter() - t
        split.add(outcome.split)
        total_agent_s += sum(p.agent_s for p in outcome.pairs)
        progress.advance(task.runs, task.episodes)
        if total_agent_s > config.limits.total_s:
            raise SubmissionError(
                f"submission {Path(config.path).name}: used up its total time budget of "
                f"{config.limits.total_s:g} s (all workers together)"
            )
    return split


def _reference_tasks(
    store: Store, partner_set: PartnerSet, specs: list, references: Sequence[Reference]
) -> list[Task]:
    """Reference tasks: the floor for every (partner, layout) without a floor result yet, the
    other references for every (partner, layout) without a (non-floor) reference result yet,
    less the runs copied from the bundled results file (`import_shipped`)."""
    have_ref = _reference_returns(store, partner_set.version, references)
    have_floor = floor_returns(store, partner_set.version, references)
    tasks = []
    for reference in with_floor(references):
        have = have_floor if reference.floor else have_ref
        missing = [
            Pair(
                s.id,
                str(s.category),
                s.layout,
                DEFAULT_EPISODES,
                game_seed(DEFAULT_SEED, s.layout),
            )
            for s in specs
            if (s.id, s.layout) not in have
        ]
        # what the bundled results file ships is copied, not computed
        missing = import_shipped(store, reference, partner_set.version, missing)
        for batch in by_layout(missing):  # one task per reference and layout
            tasks.append(Task(batch, reference, partner_set.module_name, Limits()))
    return tasks


def by_layout(pairs: Sequence[Pair]) -> list[tuple[Pair, ...]]:
    """The pairs grouped into one batch per layout, in their order of first appearance."""
    groups: dict[str, list[Pair]] = {}
    for pair in pairs:
        groups.setdefault(pair.layout, []).append(pair)
    return [tuple(g) for g in groups.values()]
