"""Load test of `ahtbench serve` on loopback: 20 simulated participants play 10 games each at
once over websockets, at the default tick (150 ms). Games are 6 steps (``--steps 6``) so that
the test takes about 12 s; a tick's work does not depend on the game's length. The same run
with its figures: ``python -m ahtbench.web.loadtest --clients 20 --games 10 --steps 6``."""

from __future__ import annotations

import pytest

pytest.importorskip("websockets")
pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

from ahtbench.web.loadtest import run_load_test  # noqa: E402

CLIENTS, GAMES, STEPS = 20, 10, 6


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    db = tmp_path_factory.mktemp("load") / "results.sqlite"
    result = run_load_test(db, clients=CLIENTS, games=GAMES, steps=STEPS)
    print("\n".join(result.lines()))  # the server-side p99 tick latency, shown with -s
    return result


def test_every_game_of_every_client_completes(report):
    assert report.games == report.complete == CLIENTS * GAMES
    assert report.ticks == CLIENTS * GAMES * STEPS


def test_under_one_percent_of_ticks_are_late(report):
    assert report.late_share < 0.01


def test_server_memory_stays_flat_over_ten_games_each(report):
    # after the first round (20 games) and after all 200: within 8 MiB
    assert report.rss_end_mib - report.rss_first_mib < 8


@pytest.mark.slow
def test_full_length_games_under_load(tmp_path):
    """The same at full length: 20 clients x 10 games x 400 steps (about 10 minutes)."""
    result = run_load_test(tmp_path / "results.sqlite", clients=CLIENTS, games=GAMES, steps=400)
    print("\n".join(result.lines()))
    assert result.complete == CLIENTS * GAMES and result.late_share < 0.01
    assert result.rss_end_mib - result.rss_first_mib < 8
