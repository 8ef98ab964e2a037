"""Train fit: a reference entry's return with its own training partners, played as the evaluator
plays its held-out partners (the same game seeds, partner seeds and episodes per seat), stored in
the results file beside its held-out runs.

Beside the held-out numbers it tells whether an entry failed to learn (low with its own partners
too) or failed to generalize (high with them, low with the held-out ones). An entry's training
partners are the ones its manifest names (`partners`, each at each of its `speeds`); SP's is
itself. They are train-visible by construction: population agents under
``<entries>/<layout>/population/`` (rebuilt by `ahtbench train-reference`; their weights are not
in the repository) and registered partners such as `bc-train`. A run is stored as a submission
of kind `TRAIN_FIT_KIND`, which the leaderboard never ranks (`leaderboard.results`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ahtbench import __version__
from ahtbench.errors import UserError
from ahtbench.evaluate.config import DEFAULT_EPISODES, DEFAULT_SEED
from ahtbench.evaluate.pairs import game_seed, partner_seed, play_pair
from ahtbench.hashing import sha256_file
from ahtbench.store import RunKey, Store, SubmissionRecord
from ahtbench.train.entries import ENTRIES, TRAINING_SEEDS, Entry

TRAIN_FIT_KIND = "train-fit"
TRAIN_FIT_CATEGORY = "training-partner"
SELF = "self"  # SP's training partner: the agent itself


def train_fit_name(entry: Entry, training_seed: int) -> str:
    """The name a training seed's train-fit runs are stored under."""
    return f"{entry.seed_label(training_seed)} with its training partners"


def run_label(partner_id: str, speed: float, speeds: Sequence[float]) -> str:
    """A train-fit run's partner: the partner id, with ``@p=<speed>`` for an entry trained with
    its partners at more than one speed (BR(H_speed): ``sp-s0/cramped_room-v1@p=0``)."""
    return partner_id if tuple(speeds) == (1.0,) else f"{partner_id}@p={speed:g}"


def speed_of(label: str) -> float:
    """The speed of a `run_label` (1 when it names none)."""
    return float(label.rsplit("@p=", 1)[1]) if "@p=" in label else 1.0


@dataclass(frozen=True)
class FitPlan:
    """One entry's training seed on one layout: its checkpoint and training partners."""

    entry: Entry
    training_seed: int
    layout: str
    checkpoint: Path
    partners: tuple[str, ...]  # partner ids; (SELF,) for SP
    speeds: tuple[float, ...]
    unavailable: str | None = None
    """why its training partners cannot be played here (None: they can): a population agent
    whose weights are not on this machine, or differ from the ones it trained with"""


def plan_train_fit(
    entries_dir: Path,
    layouts: Sequence[str],
    entry_keys: Sequence[str] | None = None,
    training_seeds: Sequence[int] = TRAINING_SEEDS,
) -> list[FitPlan]:
    """The train-fit evaluations there are checkpoints for (in entry, seed, layout order)."""
    from ahtbench import nets

    plans = []
    for key in entry_keys or list(ENTRIES):
        entry = ENTRIES[key]
        for k in training_seeds:
            for layout in layouts:
                path = entries_dir / layout / entry.checkpoint_name(k)
                try:
                    extra = nets.read_manifest(path).extra
                except (OSError, nets.CheckpointError):
                    continue  # no trained checkpoint here: nothing to fit
                partners = tuple(extra.get("partners") or ()) or (SELF,)
                speeds = tuple(float(s) for s in extra.get("speeds") or (1.0,))
                why = _unavailable(entries_dir, layout, partners, extra.get("partner_sha256"))
                plans.append(FitPlan(entry, k, layout, path, partners, speeds, why))
    return plans


def _unavailable(
    entries_dir: Path, layout: str, partners: Sequence[str], trained_with: dict | None
) -> str | None:
    """Why these training partners cannot be played as the entry met them, or None.

    Population weights are rebuilt on each machine, and a rebuilt agent need not be the same
    bits, so a population partner is played only if its weights are the ones the entry's
    manifest records (`partner_sha256`). A registered partner is checked by the registry itself
    against the sha256 it pins."""
    for pid in partners:
        path = _population_file(entries_dir, pid, layout)
        if path is None:
            continue
        if not path.is_file():
            return f"the weights of {pid} are not on this machine (ahtbench train-reference)"
        if not trained_with or pid not in trained_with:
            return "its manifest does not record the sha256 of the partners it trained with"
        if sha256_file(path) != trained_with[pid]:
            return f"the weights of {pid} here are not the ones it trained with"
    return None


def _population_file(entries_dir: Path, partner_id: str, layout: str) -> Path | None:
    """Where a population partner's weights are (None: not a population agent)."""
    from ahtbench.train.entries import self_play_seed

    name = partner_id.split("/", 1)[0]
    if partner_id == SELF or self_play_seed(name) is None:
        return None
    return entries_dir / layout / "population" / f"{name}.pt"


def _partner(plan: FitPlan, partner_id: str, entries_dir: Path):
    from ahtbench import nets
    from ahtbench.partners import REGISTRY

    if partner_id == SELF:
        return nets.PolicyAgent.from_checkpoint(plan.checkpoint)
    path = _population_file(entries_dir, partner_id, plan.layout)
    if path is not None:
        return nets.PolicyAgent.from_checkpoint(path)
    return REGISTRY.load_for_training(partner_id)  # refuses a held-out id


def _record(plan: FitPlan, entries_dir: Path) -> SubmissionRecord:
    from ahtbench.evaluate import PartnerSet

    inputs = {}
    for pid in plan.partners:
        path = plan.checkpoint if pid == SELF else _population_file(entries_dir, pid, plan.layout)
        if path is not None:
            inputs[pid] = sha256_file(path)
    try:
        shown = str(plan.checkpoint.resolve().relative_to(entries_dir.resolve().parent.parent))
    except ValueError:
        shown = str(plan.checkpoint)
    return SubmissionRecord(
        name=train_fit_name(plan.entry, plan.training_seed),
        kind=TRAIN_FIT_KIND,
        path=shown,
        sha256=sha256_file(plan.checkpoint),
        inputs=inputs,
        ahtbench_version=__version__,
        partner_set_version=PartnerSet().version,
    )


def evaluate_train_fit(
    plans: Sequence[FitPlan],
    db: Path,
    entries_dir: Path,
    episodes: int = DEFAULT_EPISODES,
    seed: int = DEFAULT_SEED,
    progress: Callable[[str], None] | None = None,
) -> int:
    """Play and store every run of `plans` not yet stored (plans whose partners are
    `unavailable` are skipped: say why); returns the number of runs written.

    Raises:
        UserError: a partner that is held out (never a training partner).
    """
    from ahtbench import nets
    from ahtbench.partners import biases

    written = 0
    with Store(db) as store:
        for plan in plans:
            if plan.unavailable:
                continue
            record = _record(plan, entries_dir)
            sub = store.submission_id(record)
            done = store.finished(sub)
            agent = nets.PolicyAgent.from_checkpoint(plan.checkpoint)
            seed_l = game_seed(seed, plan.layout)
            for pid in plan.partners:
                for speed in plan.speeds:
                    label = run_label(pid, speed, plan.speeds)
                    keys = [
                        RunKey(label, TRAIN_FIT_CATEGORY, plan.layout, s, seed_l, episodes)
                        for s in (0, 1)
                    ]
                    if all(k in done for k in keys):
                        continue
                    partner = _partner(plan, pid, entries_dir)
                    if speed != 1.0:
                        partner = biases.slowed(partner, speed)
                    outcome = play_pair(
                        agent, partner, plan.layout, episodes, seed_l, partner_seed(seed_l, label)
                    )
                    written += store.record_runs(
                        sub, list(zip(keys, outcome.run_results(), strict=True))
                    )
            if progress is not None:
                progress(f"{plan.layout}: {record.name}: {len(plan.partners)} partners")
    return written


def check_entry_keys(keys: Sequence[str]) -> None:
    unknown = [k for k in keys if k not in ENTRIES]
    if unknown:
        raise UserError(f"unknown entry {unknown[0]!r}: choose from {', '.join(ENTRIES)}")
