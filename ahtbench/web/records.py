"""People's games in the results store: their own two tables, the runs they add, and replay.

Every game gets a row in ``human_games`` when it starts (status ``playing``) and is finished in
place: ``complete``, ``incomplete`` (the connection dropped, or the client flooded) or
``failed`` (the agent crashed or broke a sandbox limit); a row left ``playing`` is a game the
server was stopped in. ``human_steps`` holds every step: both
players' actions, whether the agent missed the tick, the person's time to the key, the tick's
latency, the reward and the state after the step (the state after reset is on the game's row),
so `replay_game` can step the record through the engine and compare every transition.

A complete game is also stored as a run of its agent with partner ``human:<study>`` (category
``human``; ``human-short`` for games shorter than 400 steps, which only tests and practice use),
one episode, seat = the agent's seat, seed = the game's seed. Incomplete and failed games are
stored as failed runs, which no score counts. The tables are created with CREATE TABLE IF NOT
EXISTS inside a BEGIN IMMEDIATE transaction, so servers that open one file at once are safe.
"""

from __future__ import annotations

import concurrent.futures
import sqlite3
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import HORIZON
from ahtbench.overcooked.layouts import get_layout
from ahtbench.store import RunKey, RunResult, Store, now
from ahtbench.web.game import Game, decode_state, encode_state

HUMAN_CATEGORY = "human"
SHORT_CATEGORY = "human-short"
HUMAN_CATEGORIES = (HUMAN_CATEGORY, SHORT_CATEGORY)

TABLES = (
    """CREATE TABLE IF NOT EXISTS human_games (
        id INTEGER PRIMARY KEY,
        study TEXT NOT NULL,
        participant TEXT NOT NULL,          -- random hex id, nothing else about the person
        participant_index INTEGER NOT NULL, -- the order in which participants first played
        game_index INTEGER NOT NULL,        -- the participant's game number in the study order
        submission_id INTEGER NOT NULL REFERENCES submissions(id),
        agent_name TEXT NOT NULL,
        agent_sha256 TEXT NOT NULL,
        layout TEXT NOT NULL,
        human_seat INTEGER NOT NULL CHECK (human_seat IN (0, 1)),
        seed INTEGER NOT NULL,              -- engine.reset seed
        agent_seed INTEGER NOT NULL,        -- the agent's reset seed
        steps INTEGER NOT NULL,             -- planned episode length
        tick_s REAL NOT NULL,
        initial_state BLOB NOT NULL,
        status TEXT NOT NULL
            CHECK (status IN ('playing', 'complete', 'incomplete', 'failed')),
        reason TEXT,
        steps_played INTEGER NOT NULL DEFAULT 0,
        return REAL,
        agent_missed INTEGER,
        late_ticks INTEGER,
        dropped_malformed INTEGER,
        dropped_oversized INTEGER,
        dropped_flood INTEGER,
        started TEXT NOT NULL,
        finished TEXT
    )""",
    """CREATE TABLE IF NOT EXISTS human_steps (
        game_id INTEGER NOT NULL REFERENCES human_games(id) ON DELETE CASCADE,
        step INTEGER NOT NULL,
        action0 INTEGER NOT NULL,
        action1 INTEGER NOT NULL,
        agent_missed INTEGER NOT NULL,
        agent_lag INTEGER NOT NULL,         -- steps the agent's answer was late (0: on time)
        human_ms REAL NOT NULL,             -- -1: no key this step
        latency_ms REAL NOT NULL,
        reward REAL NOT NULL,
        state BLOB NOT NULL,                -- after the step
        PRIMARY KEY (game_id, step)
    ) WITHOUT ROWID""",
)


@contextmanager
def write(store: Store) -> Iterator[sqlite3.Connection]:
    """One BEGIN IMMEDIATE transaction on the store's connection, committed or rolled back."""
    if hasattr(store, "write"):  # the store's own, which also waits out busy writers
        with store.write() as db:
            yield db
        return
    db = store.db
    db.execute("BEGIN IMMEDIATE")
    try:
        yield db
        db.execute("COMMIT")
    except BaseException:
        if db.in_transaction:
            db.execute("ROLLBACK")
        raise


def ensure_tables(store: Store) -> None:
    """Create the human tables if missing (safe when several processes do it at once)."""
    with write(store) as db:
        for statement in TABLES:
            db.execute(statement)


@dataclass(frozen=True)
class GameStart:
    """The row a game starts with: who plays what."""

    study: str
    participant: str
    submission_id: int
    agent_name: str
    agent_sha256: str
    seed: int
    agent_seed: int
    steps: int
    tick_s: float


@dataclass
class Drops:
    """Client messages dropped in one game, by why."""

    malformed: int = 0
    oversized: int = 0
    flood: int = 0


def human_partner_id(study: str) -> str:
    return f"human:{study}"


class GameStore:
    """The results store as the server uses it: one connection on one writer thread.

    SQLite connections belong to the thread that made them, and a commit waits for the disk, so
    every call runs on this object's own thread and returns a future the game loop can await.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._thread = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="store")
        self._store: Store | None = None
        self.call(self._open).result()

    def call(self, fn, *args) -> concurrent.futures.Future:
        return self._thread.submit(fn, *args)

    def _open(self) -> None:
        self._store = Store(self.path)
        ensure_tables(self._store)

    def close(self) -> None:
        def shut() -> None:
            if self._store is not None:
                self._store.close()
                self._store = None

        self._thread.submit(shut).result()
        self._thread.shutdown()

    # -- on the writer thread -----------------------------------------------------------------

    def submission_id(self, record) -> int:
        return self._store.submission_id(record)

    @staticmethod
    def _slot(db: sqlite3.Connection, study: str, participant: str) -> tuple[int, int]:
        """(participant number, number of complete games) of a participant in a study."""
        row = db.execute(
            "SELECT participant_index FROM human_games WHERE study = ? AND participant = ? LIMIT 1",
            (study, participant),
        ).fetchone()
        if row is None:
            index = db.execute(
                "SELECT COUNT(DISTINCT participant) FROM human_games WHERE study = ?", (study,)
            ).fetchone()[0]
            return index, 0
        done = db.execute(
            "SELECT COUNT(*) FROM human_games WHERE study = ? AND participant = ? "
            "AND status = 'complete'",
            (study, participant),
        ).fetchone()[0]
        return row[0], done

    def begin_game(
        self, study: str, participant: str, plan: Callable[[tuple[int, int]], tuple | None]
    ) -> tuple[int, tuple[int, int], GameStart, Game] | None:
        """Number the participant and insert the `playing` row of their next game, in one
        transaction (so participants who arrive together get distinct numbers).

        Args:
            plan: (participant number, complete games) -> (GameStart, Game), or None when the
                participant has played the whole study.

        Returns:
            (game id, the slot, the GameStart, the Game), or None from `plan`.
        """
        with write(self._store) as db:
            index = GameStore._slot(db, study, participant)
            planned = plan(index)
            if planned is None:
                return None
            start, game = planned
            cur = db.execute(
                "INSERT INTO human_games (study, participant, participant_index, game_index, "
                "submission_id, agent_name, agent_sha256, layout, human_seat, seed, agent_seed, "
                "steps, tick_s, initial_state, status, started) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, 'playing', ?)",
                (
                    start.study,
                    start.participant,
                    index[0],
                    index[1],
                    start.submission_id,
                    start.agent_name,
                    start.agent_sha256,
                    game.layout.name,
                    game.human_seat,
                    start.seed,
                    start.agent_seed,
                    start.steps,
                    start.tick_s,
                    game.log.states[0],
                    now(),
                ),
            )
            return cur.lastrowid, index, start, game

    def finish_game(
        self,
        game_id: int,
        start: GameStart,
        game: Game,
        status: str,
        reason: str | None,
        drops: Drops,
        late_ticks: int,
        started: str,
        wall_s: float,
    ) -> None:
        """Store every step, finish the game's row, and add its run (done or failed)."""
        log = game.log
        n = len(log.actions)
        with write(self._store) as db:
            db.executemany(
                "INSERT INTO human_steps (game_id, step, action0, action1, agent_missed, "
                "agent_lag, human_ms, latency_ms, reward, state) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    (
                        game_id,
                        t,
                        log.actions[t][0],
                        log.actions[t][1],
                        int(log.agent_missed[t]),
                        log.agent_lag[t],
                        log.human_ms[t],
                        log.latency_ms[t] if t < len(log.latency_ms) else -1.0,
                        log.rewards[t],
                        log.states[t + 1],
                    )
                    for t in range(n)
                ),
            )
            db.execute(
                "UPDATE human_games SET status = ?, reason = ?, steps_played = ?, return = ?, "
                "agent_missed = ?, late_ticks = ?, dropped_malformed = ?, dropped_oversized = ?, "
                "dropped_flood = ?, finished = ? WHERE id = ?",
                (
                    status,
                    reason,
                    n,
                    game.score,
                    int(sum(log.agent_missed)),
                    late_ticks,
                    drops.malformed,
                    drops.oversized,
                    drops.flood,
                    now(),
                    game_id,
                ),
            )
        key = RunKey(
            partner_id=human_partner_id(start.study),
            category=HUMAN_CATEGORY if start.steps == HORIZON else SHORT_CATEGORY,
            layout=game.layout.name,
            seat=game.agent_seat,
            seed=start.seed,
            episodes=1,
        )
        if status == "complete":
            result = RunResult(
                returns=np.array([game.score]),
                shaped=np.array([game.shaped[game.agent_seat]]),
                partner_shaped=np.array([game.shaped[game.human_seat]]),
                started=started,
                wall_s=wall_s,
                submission_s=0.0,
            )
            self._store.record_run(start.submission_id, key, result)
        else:
            self._store.record_failure(
                start.submission_id, key, f"{status}: {reason}", started, wall_s
            )


# -- reading ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReplayCheck:
    """How a stored game replays: transitions that reproduced the recorded state and reward."""

    game_id: int
    transitions: int
    exact: int
    initial_exact: bool

    @property
    def agreement(self) -> float:
        return self.exact / self.transitions if self.transitions else 1.0


def game_rows(db: sqlite3.Connection, where: str = "1", params: tuple = ()) -> list[dict]:
    """The human_games rows matching an SQL condition, as dicts, oldest first."""
    cur = db.execute(f"SELECT * FROM human_games WHERE {where} ORDER BY id", params)
    names = [d[0] for d in cur.description]
    return [dict(zip(names, row, strict=True)) for row in cur]


def step_rows(db: sqlite3.Connection, game_id: int) -> list[tuple]:
    """(step, action0, action1, agent_missed, agent_lag, human_ms, latency_ms, reward, state)
    of every step of a game."""
    return db.execute(
        "SELECT step, action0, action1, agent_missed, agent_lag, human_ms, latency_ms, reward, "
        "state "
        "FROM human_steps WHERE game_id = ? ORDER BY step",
        (game_id,),
    ).fetchall()


def replay_game(db: sqlite3.Connection, game_id: int) -> ReplayCheck:
    """Reset the engine with the game's seed, step its recorded joint actions, and compare the
    state after reset and after every step (and every reward) with what was recorded."""
    (game,) = game_rows(db, "id = ?", (game_id,))
    layout = get_layout(game["layout"])
    state = engine.reset(layout, 1, game["seed"])
    initial_exact = encode_state(state) == game["initial_state"]
    exact = 0
    steps = step_rows(db, game_id)
    for step, a0, a1, *_, reward, blob in steps:
        state, r, _, _ = engine.step(state, np.array([[a0, a1]], np.int64))
        exact += encode_state(state) == blob and float(r[0]) == reward
        if encode_state(state) != blob:  # go on from the recorded state: count each transition
            state = decode_state(blob, layout, step + 1)
    return ReplayCheck(game_id, len(steps), exact, initial_exact)
