"""Our engine vs JaxMARL 0.2.0, stepped side by side from identical states with identical actions.

Every step compares observations of both seats, reward, shaped rewards, done and the full state.
Half the games start from JaxMARL's fixed reset, half from its random reset (random positions,
held items and pot statuses). The default is reduced for CI; the full run is
``AHTBENCH_PARITY_GAMES=100 pytest -m parity`` (1,000 episodes of 400 steps).
"""

import os
from collections import Counter

import pytest

from ahtbench.overcooked.layouts import LAYOUTS

pytest.importorskip("jaxmarl", reason="needs the parity extra: pip install -e '.[parity]'")
pytestmark = pytest.mark.parity

GAMES = int(os.environ.get("AHTBENCH_PARITY_GAMES", "24"))  # per layout and reset mode


@pytest.fixture(scope="module")
def parity_runs():
    """layout name -> (first difference found or None, event counts)."""
    from tests.parity import run_parity

    runs = {}
    for i, (name, layout) in enumerate(LAYOUTS.items()):
        events = Counter()
        try:
            for random_reset in (False, True):
                events += run_parity(
                    layout, GAMES, seed=100 * i + random_reset, random_reset=random_reset
                )
            runs[name] = (None, events)
        except AssertionError as err:
            runs[name] = (str(err), events)
    return runs


@pytest.mark.parametrize("name", LAYOUTS)
def test_engine_matches_jaxmarl_on_every_step(parity_runs, name):
    difference, events = parity_runs[name]
    assert difference is None, difference
    assert events["steps"] == 2 * GAMES * 400


@pytest.mark.parametrize("event", ["deliveries", "onion_in_pot", "soup_pickup", "plate_bonus"])
def test_parity_run_exercises_every_reward_event_on_every_layout(parity_runs, event):
    assert all(events[event] > 0 for _, events in parity_runs.values()), {
        name: events[event] for name, (_, events) in parity_runs.items()
    }


def test_parity_run_includes_at_least_100_deliveries(parity_runs):
    total = sum((events for _, events in parity_runs.values()), Counter())
    print(f"parity totals over {total['steps'] // 400} episodes: {dict(total)}")  # shown with -rP
    assert total["deliveries"] >= 100
