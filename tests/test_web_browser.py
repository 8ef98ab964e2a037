"""`ahtbench serve` in a real browser: headless Chromium (driven by selenium) consents, then plays
whole games by pressing arrow keys and space; the stored record must replay exactly and the
score on the page must equal the stored return. Marked `browser`; skips without Chromium,
chromedriver (Debian: apt-get install chromium chromium-driver; `.ci/run` installs them) or
the web extra.

The test saves a screenshot of a game in progress to ``$AHTBENCH_SCREENSHOT`` if set (the
README's picture: ``AHTBENCH_SCREENSHOT=docs/serve-game.png pytest tests/test_web_browser.py``),
else into its temporary folder.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import shutil
import sqlite3
import time
from pathlib import Path

import pytest

from ahtbench.web.records import game_rows, replay_game, step_rows
from tests.stored_episodes import episode_rows

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")
webdriver = pytest.importorskip("selenium.webdriver")

from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402

from ahtbench.web.loadtest import start_server, stop_server  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        CHROMIUM is None or CHROMEDRIVER is None,
        reason="headless Chromium is not installed (apt-get install chromium chromium-driver)",
    ),
]
STEPS, FPS, GAMES = 40, 20, 2
KEYS = [Keys.ARROW_LEFT, Keys.ARROW_UP, Keys.SPACE, Keys.ARROW_RIGHT, Keys.ARROW_DOWN, Keys.SPACE]


@pytest.fixture(scope="module")
def played(tmp_path_factory):
    """Two games played in Chromium: (results file, per game: page score, game id), screenshot."""
    root = tmp_path_factory.mktemp("serve")
    db = root / "results.sqlite"
    screenshot = Path(os.environ.get("AHTBENCH_SCREENSHOT") or root / "game.png")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=800,700"):
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={root / 'profile'}")
    proc, address = start_server(
        db, "--agents", "reference:chef", "--steps", str(STEPS), "--fps", str(FPS),
        "--games", str(GAMES), "--study", "browser",
    )  # fmt: skip
    driver = webdriver.Chrome(service=webdriver.ChromeService(CHROMEDRIVER), options=options)
    results = []
    try:
        driver.get(f"http://{address}/")
        assert not driver.find_element(By.ID, "start").is_enabled()  # consent first
        driver.find_element(By.ID, "agree").click()
        driver.find_element(By.ID, "start").click()
        keys = itertools.cycle(KEYS)
        body = driver.find_element(By.TAG_NAME, "body")
        shot = False
        for game in range(GAMES):
            if game:
                driver.find_element(By.ID, "next").click()
            _wait(lambda: body.get_attribute("data-state") == "playing")
            while body.get_attribute("data-state") == "playing":
                webdriver.ActionChains(driver).send_keys(next(keys)).perform()
                step = int(body.get_attribute("data-step") or 0)
                if game == 0 and step >= STEPS // 2 and not shot:
                    screenshot.parent.mkdir(parents=True, exist_ok=True)
                    driver.find_element(By.ID, "play").screenshot(str(screenshot))
                    shot = True
                time.sleep(0.03)
            _wait(lambda: body.get_attribute("data-state") == "ended")
            score = float(driver.find_element(By.ID, "final-score").text)
            hud = float(driver.find_element(By.ID, "score").get_attribute("textContent"))
            results.append((score, hud, int(body.get_attribute("data-game"))))
        driver.find_element(By.ID, "next").click()
        _wait(lambda: body.get_attribute("data-state") == "finished")
    finally:
        driver.quit()
        stop_server(proc)
    return db, results, screenshot


def _wait(condition, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "the page did not get there in time"
        time.sleep(0.02)


def test_browser_plays_whole_games_to_completion(played):
    db, results, _ = played
    with contextlib.closing(sqlite3.connect(db)) as conn:
        games = game_rows(conn)
    assert [g["status"] for g in games] == ["complete"] * GAMES
    assert all(g["steps_played"] == STEPS for g in games)


def test_key_presses_reach_the_record(played):
    db, results, _ = played
    with contextlib.closing(sqlite3.connect(db)) as conn:
        for game in game_rows(conn):
            seat = game["human_seat"]
            steps = step_rows(conn, game["id"])
            pressed = [s for s in steps if s[5] >= 0]  # human_ms >= 0: a key this step
            assert len(pressed) >= STEPS // 2
            assert {s[1 + seat] for s in pressed} - {4} <= {0, 1, 2, 3, 5}
            assert any(s[1 + seat] != 4 for s in pressed)


def test_stored_record_replays_exactly(played):
    db, results, _ = played
    with contextlib.closing(sqlite3.connect(db)) as conn:
        checks = [replay_game(conn, g["id"]) for g in game_rows(conn)]
    assert all(c.initial_exact for c in checks)
    assert sum(c.exact for c in checks) == sum(c.transitions for c in checks) == GAMES * STEPS


def test_score_on_the_page_equals_the_stored_return(played):
    db, results, _ = played
    with contextlib.closing(sqlite3.connect(db)) as conn:
        stored = {g["id"]: g["return"] for g in game_rows(conn)}
        episode = {
            seed: ret
            for seed, _, ret, _, _ in episode_rows(
                conn, "SELECT r.seed, e.data FROM run_episodes e JOIN runs r ON e.run_id = r.id"
            )
        }
        seeds = {g["id"]: g["seed"] for g in game_rows(conn)}
    for score, hud, game_id in results:
        assert score == hud == stored[game_id] == episode[seeds[game_id]]


def test_screenshot_of_a_game_in_progress_is_saved(played):
    _, _, screenshot = played
    data = screenshot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000
