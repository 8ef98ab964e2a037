"""Train fit: an entry's return with its own training partners, stored beside its held-out runs
and shown in the paper-style table (`ahtbench.evaluate.train_fit`)."""

import numpy as np
import pytest

from ahtbench import leaderboard as lb
from ahtbench import nets
from ahtbench.evaluate import EvalConfig, evaluate, train_fit
from ahtbench.evaluate.pairs import game_seed, partner_seed, play_pair
from ahtbench.leaderboard import formats as fmt
from ahtbench.leaderboard.results import RANDOM_AGENT
from ahtbench.partners import biases
from ahtbench.train import entries
from ahtbench.train import reference as ref

SMOKE = entries.BUDGETS["smoke"]
EPISODES = 3


@pytest.fixture(scope="module", autouse=True)
def own_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AHTBENCH_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """Smoke SP and BR(H_speed) (seed 0) with their train fit in a results file that also holds
    one ordinary evaluation."""
    out = tmp_path_factory.mktemp("entries")
    ref.train_reference(["cramped_room"], ["sp", "br-hspeed"], SMOKE, out, training_seeds=[0])
    db = out / "results.sqlite"
    evaluate(
        EvalConfig(
            path=str(RANDOM_AGENT), layouts=("cramped_room",), partners="idle/*", episodes=2,
            db=str(db), workers=1,
        )
    )  # fmt: skip
    plans = train_fit.plan_train_fit(out, ["cramped_room"], ["sp", "br-hspeed"], [0])
    written = train_fit.evaluate_train_fit(plans, db, out, episodes=EPISODES)
    return out, db, plans, written


def test_every_training_partner_and_speed_is_played_in_both_seats(stored):
    _, _, plans, written = stored
    assert [(p.entry.key, p.partners, p.speeds) for p in plans] == [
        ("sp", (train_fit.SELF,), (1.0,)),
        ("br-hspeed", ("sp-s0/cramped_room-v1",), (1.0, 0.0)),
    ]
    assert written == 2 * (1 + 2)


def test_a_rerun_plays_nothing(stored):
    out, db, plans, _ = stored
    assert train_fit.evaluate_train_fit(plans, db, out, episodes=EPISODES) == 0


def test_the_train_fit_cell_is_the_mean_over_partner_speeds_computed_by_hand(stored):
    out, db, _, _ = stored
    results = lb.load_results([db])
    fit = lb.paper_table(results, ["cramped_room"])
    row = next(r for r in fit.rows if r.entry == "br-hspeed")
    cell = row.fit["cramped_room"]
    # by hand: the evaluator's seeds, BR(H_speed) with sp-s0 acting at p = 1 and at p = 0
    seed = game_seed(0, "cramped_room")
    agent = nets.PolicyAgent.from_checkpoint(out / "cramped_room" / "br-hspeed.pt")
    means = {}
    for p in (1.0, 0.0):
        partner = nets.PolicyAgent.from_checkpoint(out / "cramped_room" / "population" / "sp-s0.pt")
        if p != 1.0:
            partner = biases.slowed(partner, p)
        label = f"sp-s0/cramped_room-v1@p={p:g}"
        outcome = play_pair(
            agent, partner, "cramped_room", EPISODES, seed, partner_seed(seed, label)
        )
        means[p] = outcome.returns.mean()
    assert cell.mean == pytest.approx(np.mean(list(means.values())))
    assert dict(cell.by_speed) == pytest.approx(means)
    assert cell.training_seeds == (0,) and cell.partners == 2
    view = fmt.paper_view(fit)
    column = view.headers.index("with its training partners, cramped_room")
    shown = next(r for r in view.rows if r[0].text == "BR(H_speed)")[column].text
    assert shown.startswith(f"{cell.mean:.1f} ± ") and "p=1: " in shown and "p=0: " in shown


def test_train_fit_runs_are_never_ranked_or_shown_as_submissions(stored):
    _, db, _, _ = stored
    results = lb.load_results([db])
    assert all("training partners" not in s.name for s in results.submissions)
    assert {key for key, _, _ in results.train_fit} == {"sp", "br-hspeed"}


def test_a_partner_without_weights_here_is_reported_missing_and_skipped(stored, tmp_path):
    import shutil

    out, _, _, _ = stored
    copy = tmp_path / "entries"
    shutil.copytree(out / "cramped_room", copy / "cramped_room")
    (copy / "cramped_room" / "population" / "sp-s0.pt").unlink()
    (plan,) = train_fit.plan_train_fit(copy, ["cramped_room"], ["br-hspeed"], [0])
    assert "sp-s0/cramped_room-v1" in plan.unavailable and "not on this machine" in plan.unavailable
    assert train_fit.evaluate_train_fit([plan], tmp_path / "r.sqlite", copy) == 0


def test_a_partner_rebuilt_to_other_weights_is_not_played(stored, tmp_path):
    """Population weights are rebuilt per machine: another agent under the same id is refused."""
    import shutil

    out, _, _, _ = stored
    copy = tmp_path / "entries"
    shutil.copytree(out / "cramped_room", copy / "cramped_room")
    population = copy / "cramped_room" / "population"
    shutil.copyfile(population / "sp-s0-half.pt", population / "sp-s0.pt")
    (plan,) = train_fit.plan_train_fit(copy, ["cramped_room"], ["br-hspeed"], [0])
    assert "not the ones it trained with" in plan.unavailable


def test_best_responses_record_the_sha256_of_every_partner(stored):
    out, _, _, _ = stored
    extra = nets.read_manifest(out / "cramped_room" / "br-hspeed.pt").extra
    population = out / "cramped_room" / "population"
    assert extra["partner_sha256"] == {
        "sp-s0/cramped_room-v1": nets.read_manifest(population / "sp-s0.pt").sha256
    }
