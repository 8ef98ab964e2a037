"""`ahtbench serve`: the game, its records, the study order, and the server under faults.

Server tests start ``ahtbench serve`` on a free loopback port with short, fast games
(``--steps``, ``--fps``) and play it over websockets; they skip without the web extra.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sqlite3
import textwrap
import urllib.error
import urllib.request
from collections import Counter

import numpy as np
import pytest

from ahtbench.cli import main
from ahtbench.overcooked.layouts import get_layout
from ahtbench.web.game import NO_KEY, Game
from ahtbench.web.records import GameStart, GameStore, game_rows, replay_game
from ahtbench.web.study import assignment, study_pairs
from tests.stored_episodes import episode_rows

websockets = pytest.importorskip("websockets")
pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

from ahtbench.web.app import MAX_MESSAGE_BYTES, RATE_PER_S, _Connection  # noqa: E402
from ahtbench.web.loadtest import play_client, start_server, stop_server  # noqa: E402

FAST = ("--fps", "40")


@contextlib.contextmanager
def serving(db, *options):
    proc, address = start_server(db, *options)
    try:
        yield address
    finally:
        stop_server(proc)


def rows(db) -> list[dict]:
    with contextlib.closing(sqlite3.connect(db)) as conn:
        return game_rows(conn)


def runs(db) -> list[tuple]:
    rows = episode_rows(
        db,
        "SELECT r.partner_id, r.category, r.status, r.error, s.name, e.data FROM runs r "
        "JOIN submissions s ON r.submission_id = s.id "
        "LEFT JOIN run_episodes e ON e.run_id = r.id ORDER BY r.id",
    )
    return [(*head, ret) for *head, _, ret, _, _ in rows]


def _recorded_game(tmp_path, steps=60):
    layout = get_layout("cramped_room")
    game = Game(layout, seed=123, human_seat=1, steps=steps)
    rng = np.random.default_rng(0)
    while not game.done:
        game.step(int(rng.integers(6)), int(rng.integers(6)), False, NO_KEY)
        game.note_latency(1.0)
    from ahtbench.web.players import resolve_agent

    spec = resolve_agent("random", "test")
    store = GameStore(tmp_path / "r.sqlite")
    try:
        sub_id = store.call(store.submission_id, spec.record).result()
        start = GameStart("s", "p" * 32, sub_id, spec.name, spec.sha256, 123, 7, steps, 0.1)
        gid = store.call(store.begin_game, "s", "p" * 32, lambda slot: (start, game)).result()[0]
        store.call(
            store.finish_game, gid, start, game, "complete", None, _drops(), 0, "t0", 1.0
        ).result()
    finally:
        store.close()
    return tmp_path / "r.sqlite", gid, game


def _drops():
    from ahtbench.web.records import Drops

    return Drops()


def test_serve_makes_agent_files_with_the_agent_seed(tmp_path):
    from ahtbench.web.players import resolve_agent

    agent = tmp_path / "seeded.py"
    agent.write_text(
        "from ahtbench.agent import IdleAgent\n"
        "def make_agent(layout, seed=0):\n"
        "    assert seed == 2, f'got seed {seed}'\n"
        "    return IdleAgent()\n"
    )
    spec = resolve_agent(str(agent), "test", agent_seed=2)
    assert spec.name == "seeded seed 2" and spec.record.agent_seed == 2
    assert resolve_agent("random", "test", agent_seed=2).name == "random"  # a built-in: no seed


# -- the game and its records ---------------------------------------------------------------------


def test_stored_game_replays_exactly_in_the_engine(tmp_path):
    db, gid, game = _recorded_game(tmp_path)
    with contextlib.closing(sqlite3.connect(db)) as conn:
        check = replay_game(conn, gid)
    assert check.initial_exact and check.transitions == 60 and check.exact == 60


def test_replay_detects_a_changed_action(tmp_path):
    db, gid, _ = _recorded_game(tmp_path)
    with contextlib.closing(sqlite3.connect(db)) as conn:
        # every action becomes another move: some transitions no longer reproduce
        conn.execute("UPDATE human_steps SET action0 = (action0 + 1) % 4 WHERE game_id = ?", (gid,))
        conn.commit()
        check = replay_game(conn, gid)
    assert check.exact < check.transitions


def test_complete_game_is_a_run_with_partner_human_study(tmp_path):
    db, _, game = _recorded_game(tmp_path)
    ((partner, category, status, _, name, ret),) = runs(db)
    assert (partner, category, status, name) == ("human:s", "human-short", "done", "random")
    assert ret == game.score


# -- the study order ------------------------------------------------------------------------------


def test_study_order_puts_every_pair_at_every_position_equally_often():
    pairs = study_pairs([["a", "b"], ["a", "b"], ["a"]], ["a", "b"])
    assert len(pairs) == 5
    n = len(pairs)
    for position in range(n):
        played = Counter(
            (assignment(pairs, p, position).agent, assignment(pairs, p, position).layout)
            for p in range(n)
        )
        assert set(played) == set(pairs) and set(played.values()) == {1}


def test_study_order_gives_each_participant_every_pair_once():
    pairs = study_pairs([["a"], ["a"]], ["a"])
    for p in range(4):
        order = [assignment(pairs, p, k) for k in range(2)]
        assert sorted(a.agent for a in order) == [0, 1]


def test_study_order_plays_each_pair_from_both_seats():
    pairs = study_pairs([["a"], ["a"]], ["a"])
    plans = [assignment(pairs, p, k) for p in range(4) for k in range(2)]
    seats = {(a.agent, a.human_seat) for a in plans}
    assert seats == {(0, 0), (0, 1), (1, 0), (1, 1)}


# -- messages a client sends ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "message, kind",
    [
        ("not json", "malformed"),
        ("[1, 2]", "malformed"),
        ('{"type": "action", "action": 9}', "malformed"),
        ('{"type": "action", "action": true}', "malformed"),
        ('{"type": "start", "participant": "../../etc/passwd"}', "malformed"),
        ("x" * (MAX_MESSAGE_BYTES + 1), "oversized"),
        ("[" * 500 + "]" * 500, "malformed"),
    ],
)
def test_bad_messages_are_dropped_and_counted(message, kind):
    conn = _Connection(ws=None, server=type("S", (), {"config": None})())
    conn.on_message(message, None)
    assert getattr(conn.drops, kind) == 1 and conn.key is None


def test_a_valid_key_is_taken_once():
    conn = _Connection(ws=None, server=type("S", (), {"config": None})())
    conn.on_message('{"type": "action", "action": 5}', None)
    assert conn.take_key()[0] == 5 and conn.take_key() == (4, NO_KEY)


def test_messages_beyond_the_rate_are_dropped_as_flood():
    conn = _Connection(ws=None, server=type("S", (), {"config": None})())
    for _ in range(int(RATE_PER_S) + 50):
        conn.on_message('{"type": "action", "action": 1}', None)
    assert 40 <= conn.drops.flood <= 50


# -- the command line -----------------------------------------------------------------------------


def test_serve_refuses_a_public_host_without_a_token(capsys):
    assert main(["serve", "--host", "0.0.0.0", "--agents", "random"]) == 2
    assert "--token" in capsys.readouterr().err


def test_serve_refuses_an_unknown_agent(capsys):
    assert main(["serve", "--agents", "no_such_agent"]) == 2
    assert "unknown agent 'no_such_agent'" in capsys.readouterr().err


# -- the server -----------------------------------------------------------------------------------


async def _play(address, games=1, **kw):
    return await play_client(address, games, seed=0, **kw)


def test_games_over_websockets_are_stored_and_replay(tmp_path):
    db = tmp_path / "r.sqlite"
    options = ("--agents", "reference:chef", "random", "--steps", "30", "--games", "2")
    with serving(db, *options, *FAST) as address:
        *ends, finished = asyncio.run(_play(address, games=3))
    assert address.startswith("127.0.0.1:")  # loopback unless --host says otherwise
    assert [e["status"] for e in ends] == ["complete", "complete"]
    assert finished["type"] == "finished"  # the participant has played the whole study
    games = rows(db)
    assert {g["agent_name"] for g in games} == {"reference:chef", "random"}
    assert len({g["participant"] for g in games}) == 1
    with contextlib.closing(sqlite3.connect(db)) as conn:
        for g in games:
            check = replay_game(conn, g["id"])
            assert check.initial_exact and check.exact == check.transitions == 30
    assert [e["score"] for e in ends] == [g["return"] for g in games]


async def _leave_after(address, steps):
    async with websockets.connect(f"ws://{address}/ws") as ws:
        await ws.send(json.dumps({"type": "start", "participant": None}))
        frames = 0
        while frames < steps:
            if json.loads(await ws.recv())["type"] == "frame":
                frames += 1


def test_a_client_that_leaves_mid_game_is_stored_incomplete_while_others_play_on(tmp_path):
    db = tmp_path / "r.sqlite"

    async def both(address):
        return await asyncio.gather(_leave_after(address, 5), _play(address))

    with serving(db, "--agents", "random", "--steps", "40", *FAST) as address:
        _, ends = asyncio.run(both(address))
    assert ends[0]["status"] == "complete"
    by_status = {g["status"]: g for g in rows(db)}
    assert set(by_status) == {"complete", "incomplete"}
    assert "the client left" in by_status["incomplete"]["reason"]
    assert by_status["incomplete"]["steps_played"] < 40
    statuses = sorted(r[2] for r in runs(db))
    assert statuses == ["done", "failed"]  # the incomplete game is a failed run: never scored


AGENTS = {
    "crash": """
        class Agent:
            def __init__(self, layout):
                self.t = 0
            def reset(self, n, seed):
                self.t = 0
            def act(self, obs):
                self.t += 1
                if self.t > 3:
                    raise RuntimeError("boom")
                return [4]
    """,
    "hang": """
        import time
        class Agent:
            def __init__(self, layout):
                self.t = 0
            def reset(self, n, seed):
                self.t = 0
            def act(self, obs):
                self.t += 1
                if self.t > 3:
                    time.sleep(3600)
                return [4]
    """,
    "slow": """
        import time
        class Agent:
            def __init__(self, layout):
                pass
            def reset(self, n, seed):
                pass
            def act(self, obs):
                time.sleep(0.06)
                return [5]
    """,
}


def _agent_files(tmp_path):
    paths = []
    for name, source in AGENTS.items():
        path = tmp_path / f"{name}.py"
        path.write_text(textwrap.dedent(source))
        paths.append(f"{name}={path}")
    return paths


def test_crashing_hanging_and_slow_agents_never_stop_the_game(tmp_path):
    db = tmp_path / "r.sqlite"
    options = ("--agents", *_agent_files(tmp_path), "random", "--steps", "60", "--call-timeout")
    with serving(db, *options, "1", *FAST) as address:

        async def four():
            return await asyncio.gather(*(play_client(address, 1, seed=i) for i in range(4)))

        ends = [e for client in asyncio.run(four()) for e in client]
    games = {g["agent_name"]: g for g in rows(db)}
    assert set(games) == {"crash", "hang", "slow", "random"}
    assert all(g["steps_played"] == 60 for g in games.values())  # every game ran to its end
    assert games["crash"]["status"] == "failed" and "boom" in games["crash"]["reason"]
    assert games["hang"]["status"] == "failed" and "1 s" in games["hang"]["reason"]
    assert games["crash"]["agent_missed"] >= 56 and games["hang"]["agent_missed"] >= 56
    # 60 ms per call at a 25 ms tick: the slow agent's answers come every third tick or so
    assert games["slow"]["status"] == "complete" and 20 <= games["slow"]["agent_missed"] < 55
    with contextlib.closing(sqlite3.connect(db)) as conn:
        lags = conn.execute(
            "SELECT agent_lag FROM human_steps WHERE game_id = ? AND agent_missed = 0",
            (games["slow"]["id"],),
        ).fetchall()
    assert lags and min(lag for (lag,) in lags) >= 2
    assert games["random"]["status"] == "complete" and games["random"]["agent_missed"] < 6
    assert sorted(e["status"] for e in ends) == ["complete", "complete", "failed", "failed"]


async def _abuse(address):
    """Garbage, binary, a 1 MB message and a flood of 5000 keys during one game."""
    async with websockets.connect(f"ws://{address}/ws", max_size=None) as ws:
        await ws.send(json.dumps({"type": "start", "participant": None}))
        while json.loads(await ws.recv())["type"] != "frame":
            pass
        try:
            await ws.send("garbage{")
            await ws.send(b"\x00\xff binary")
            await ws.send("x" * (1 << 20))
            for _ in range(5000):
                await ws.send('{"type": "action", "action": 2}')
            while json.loads(await ws.recv())["type"] != "end":
                pass
        except websockets.ConnectionClosed:
            return None


def test_garbage_a_1mb_message_and_a_flood_are_dropped_counted_and_others_play_on(tmp_path):
    db = tmp_path / "r.sqlite"

    async def both(address):
        return await asyncio.gather(_abuse(address), _play(address))

    # at the default tick, where "late" means a quarter tick (37.5 ms)
    with serving(db, "--agents", "random", "--steps", "12") as address:
        _, ends = asyncio.run(both(address))
        page = urllib.request.urlopen(f"http://{address}/", timeout=10).read()  # still serving
    assert ends[0]["status"] == "complete" and b"Cook with an AI partner" in page
    abused = max(rows(db), key=lambda g: g["dropped_flood"] or 0)
    assert abused["dropped_malformed"] >= 2 and abused["dropped_oversized"] == 1
    assert abused["dropped_flood"] > 2000
    assert abused["status"] == "incomplete" and "flooded" in abused["reason"]
    others = [g for g in rows(db) if g["id"] != abused["id"]]
    assert all(g["status"] == "complete" and g["late_ticks"] <= 1 for g in others)


def test_a_token_guards_the_page_and_the_socket(tmp_path):
    db = tmp_path / "r.sqlite"
    token = "t" * 20
    with serving(db, "--agents", "random", "--token", token, "--steps", "5", *FAST) as address:
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(f"http://{address}/", timeout=10)
        page = urllib.request.urlopen(f"http://{address}/?token={token}", timeout=10).read()
        assert b"Cook with an AI partner" in page

        async def refused():
            async with websockets.connect(f"ws://{address}/ws") as ws:
                await ws.send(json.dumps({"type": "start", "participant": None}))
                await ws.recv()

        with pytest.raises(websockets.exceptions.WebSocketException):
            asyncio.run(refused())


def test_watch_shows_two_agents_playing_and_stores_nothing(tmp_path):
    db = tmp_path / "r.sqlite"

    async def watch(address):
        frames = []
        async with websockets.connect(f"ws://{address}/ws") as ws:
            await ws.send(json.dumps({"type": "start", "participant": None}))
            while True:
                message = json.loads(await ws.recv())
                frames.append(message)
                if message["type"] == "end":
                    return frames

    options = ("--watch", "random,reference:chef", "--steps", "30", *FAST)
    with serving(db, *options) as address:
        messages = asyncio.run(watch(address))
    assert messages[0]["watch"] == ["random", "reference:chef"]
    assert sum(m["type"] == "frame" for m in messages) == 31
    assert messages[-1]["status"] == "complete"
    assert not db.exists()
