"""The ASGI app (Starlette) and the websocket game loop behind `ahtbench serve`.

Protocol (JSON text messages over ``/ws``):

* client -> server: ``{"type": "start", "participant": ID | null}`` after consent, then
  ``{"type": "action", "action": 0..5}`` per key press (0 up, 1 down, 2 right, 3 left, 4 stay,
  5 interact), and ``start`` again for the next game;
* server -> client: ``game`` (the kitchen, the person's seat, the tick), one ``frame`` per tick,
  ``end`` (final score and status), or ``finished`` once the participant has played the study.

Anything else a client sends is dropped and counted on the game's row: text that is not such a
message (malformed), a message over `MAX_MESSAGE_BYTES` (oversized), or messages beyond
`RATE_PER_S` a second (flood). A client that floods past `FLOOD_CLOSE` dropped messages in a
game is disconnected and its game stored as incomplete. Client text is only ever parsed as JSON
and compared with fixed values; none of it becomes a path, a query fragment or a file.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import re
import secrets
import time
from contextlib import asynccontextmanager
from dataclasses import dataclass, field

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, PlainTextResponse
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from ahtbench.overcooked.engine import N_ACTIONS, Action
from ahtbench.overcooked.layouts import get_layout
from ahtbench.sandbox import STARTUP_S, Limits
from ahtbench.store import now
from ahtbench.web import page
from ahtbench.web.game import DEFAULT_TICK_S, LATE_SHARE, NO_KEY, Game
from ahtbench.web.players import AgentSeat, AgentSpec
from ahtbench.web.records import Drops, GameStart, GameStore
from ahtbench.web.study import assignment, study_pairs

MAX_MESSAGE_BYTES = 1024
RATE_PER_S = 60.0  # a held arrow key repeats about 30 times a second
FLOOD_CLOSE = 2000
# The transport refuses frames above this outright (and closes); smaller oversized ones are read,
# dropped and counted, so a 1 MB message costs the sender its message, not its game.
TRANSPORT_MAX_BYTES = 2 << 20
_PARTICIPANT = re.compile(r"[0-9a-f]{32}")


@dataclass(frozen=True)
class ServeConfig:
    """What a server offers: its agents, layouts, tick and study, and where it stores games.

    Attributes:
        agents: the agents, resolved (see `ahtbench.web.players.resolve_agent`).
        layouts: layout names the study draws from.
        db: the results file.
        study: the study name; games are stored with partner ``human:<study>``.
        tick_s: seconds per engine step.
        steps: steps per game (400; fewer only for tests and practice, stored apart).
        games_per_participant: games each participant plays (default: one per agent and layout).
        token: access token every request must carry (required off loopback), or None.
        limits: the sandbox limits (the evaluator's by default).
        watch: two agents to show playing each other instead (for debugging by eye; nothing
            is stored).
    """

    agents: tuple[AgentSpec, ...]
    layouts: tuple[str, ...]
    db: str
    study: str = "default"
    tick_s: float = DEFAULT_TICK_S
    steps: int = 400
    games_per_participant: int | None = None
    token: str | None = None
    limits: Limits = field(default_factory=Limits)
    watch: tuple[AgentSpec, AgentSpec] | None = None

    @property
    def pairs(self) -> list[tuple]:
        plays = [[lay for lay in self.layouts if a.plays(lay)] for a in self.agents]
        return study_pairs(plays, self.layouts)

    @property
    def n_games(self) -> int:
        return self.games_per_participant or len(self.pairs)


class _Server:
    """State shared by all connections: the config, the store, the agents' store ids."""

    def __init__(self, config: ServeConfig) -> None:
        self.config = config
        self.store: GameStore | None = None
        self.submission_ids: list[int] = []
        if config.watch is None:  # watching two agents stores nothing
            self.store = GameStore(config.db)
            self.submission_ids = [
                self.store.call(self.store.submission_id, a.record).result() for a in config.agents
            ]


class _Connection:
    """One websocket: reads client messages as they come and plays games one after another."""

    def __init__(self, ws: WebSocket, server: _Server) -> None:
        self.ws = ws
        self.server = server
        self.config = server.config
        self.closed = False
        self.start_requests: asyncio.Queue = asyncio.Queue(maxsize=1)
        self.drops = Drops()
        self.key: int | None = None
        self.key_ms = NO_KEY
        self.frame_sent = time.perf_counter()
        self._tokens = RATE_PER_S
        self._refilled = time.perf_counter()
        self.flooded = False
        self.watched = 0

    # -- reading ---------------------------------------------------------------------------

    async def read(self) -> None:
        try:
            while True:
                message = await self.ws.receive()
                if message["type"] == "websocket.disconnect":
                    break
                self.on_message(message.get("text"), message.get("bytes"))
                # Queued messages are returned without a pause: let the games' ticks run
                # between them, so a flooding client cannot hold up anyone else's game.
                await asyncio.sleep(0)
                if self.drops.flood > FLOOD_CLOSE:
                    self.flooded = True
                    await self.ws.close(code=1008)
                    break
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass
        finally:
            self.closed = True
            if self.start_requests.empty():
                self.start_requests.put_nowait(None)

    def _allow(self) -> bool:
        t = time.perf_counter()
        self._tokens = min(RATE_PER_S, self._tokens + (t - self._refilled) * RATE_PER_S)
        self._refilled = t
        if self._tokens < 1:
            return False
        self._tokens -= 1
        return True

    def on_message(self, text: str | None, data: bytes | None) -> None:
        """Act on one client message, or drop and count it."""
        if not self._allow():
            self.drops.flood += 1
            return
        raw = text if text is not None else data
        if raw is None or len(raw) > MAX_MESSAGE_BYTES:
            self.drops.oversized += raw is not None
            self.drops.malformed += raw is None
            return
        try:
            message = json.loads(raw)
        except (ValueError, UnicodeDecodeError, RecursionError):
            self.drops.malformed += 1
            return
        kind = message.get("type") if isinstance(message, dict) else None
        if kind == "action":
            action = message.get("action")
            if type(action) is int and 0 <= action < N_ACTIONS:
                self.key = action
                self.key_ms = (time.perf_counter() - self.frame_sent) * 1000
                return
        elif kind == "start":
            pid = message.get("participant")
            if pid is None or (isinstance(pid, str) and _PARTICIPANT.fullmatch(pid)):
                if self.start_requests.empty():
                    self.start_requests.put_nowait(pid or secrets.token_hex(16))
                return
        self.drops.malformed += 1

    def take_key(self) -> tuple[int, float]:
        """The person's action for this tick (stay if no key) and their time to it."""
        key, ms = self.key, self.key_ms
        self.key, self.key_ms = None, NO_KEY
        return (int(Action.STAY), NO_KEY) if key is None else (key, ms)

    async def send(self, message: dict) -> bool:
        if self.closed:
            return False
        try:
            await self.ws.send_text(json.dumps(message, separators=(",", ":")))
        except (WebSocketDisconnect, RuntimeError, OSError):
            self.closed = True
            return False
        return True

    # -- playing ---------------------------------------------------------------------------

    async def run(self) -> None:
        reader = asyncio.create_task(self.read())
        try:
            while not self.closed:
                participant = await self.start_requests.get()
                if participant is None:
                    break
                playing = self.watch() if self.config.watch else self.play(participant)
                if not await playing:
                    break
        finally:
            reader.cancel()

    async def play(self, participant: str) -> bool:
        """Play the participant's next game; False once the connection is gone or done."""
        config, store = self.config, self.server.store

        def plan(slot: tuple[int, int]) -> tuple[GameStart, Game] | None:
            if slot[1] >= config.n_games:
                return None
            chosen = assignment(config.pairs, *slot)
            spec = config.agents[chosen.agent]
            seed = secrets.randbelow(1 << 62)
            game = Game(get_layout(chosen.layout), seed, chosen.human_seat, config.steps)
            start = GameStart(
                config.study,
                participant,
                self.server.submission_ids[chosen.agent],
                spec.name,
                spec.sha256,
                seed,
                secrets.randbelow(1 << 31),
                config.steps,
                config.tick_s,
            )
            return start, game

        begun = await asyncio.wrap_future(
            store.call(store.begin_game, config.study, participant, plan)
        )
        if begun is None:
            await self.send({"type": "finished", "participant": participant})
            return False
        game_id, slot, start, game = begun
        spec = next(a for a in config.agents if a.name == start.agent_name)
        started, wall_start = now(), time.perf_counter()
        self.drops = Drops()
        seat = AgentSeat(spec, game.layout.name, start.agent_seed, config.limits)
        late = 0
        try:
            await self.send(
                {
                    "type": "game",
                    "participant": participant,
                    "game": slot[1] + 1,
                    "games": config.n_games,
                    "seat": game.human_seat,
                    "tick_ms": config.tick_s * 1000,
                    "steps": config.steps,
                    "layout": game.layout_message(),
                }
            )
            wait = config.limits.load_s + STARTUP_S
            try:
                await asyncio.wait_for(asyncio.wrap_future(seat.start()), wait)
            except TimeoutError:
                seat.error = f"{spec.name}: did not start within {wait:g} s"
            late = await self.ticks(game, seat)
        finally:
            seat.close()
            if game.done and seat.error is None:
                status, reason = "complete", None
            elif seat.error is not None:
                status, reason = "failed", f"the agent failed: {seat.error}"
            else:
                why = "the client flooded the server" if self.flooded else "the client left"
                status, reason = "incomplete", f"{why} at step {game.t} of {game.steps}"
            await asyncio.wrap_future(
                store.call(
                    store.finish_game,
                    game_id,
                    start,
                    game,
                    status,
                    reason,
                    self.drops,
                    late,
                    started,
                    time.perf_counter() - wall_start,
                )
            )
        end = {"type": "end", "score": game.score, "status": status, "reason": reason}
        await self.send({**end, "game": game_id})
        return not self.closed

    async def ticks(self, game: Game, seat: AgentSeat, watched: AgentSeat | None = None) -> int:
        """Step `game` once a tick until it ends or the client goes; returns the late ticks.

        The person's seat takes their keys, or, when watching two agents, `watched`'s answers.
        """
        tick_s = self.config.tick_s
        seat.ask(game.agent_obs(), 0)
        if watched is not None:
            watched.ask(game.seat_obs(game.human_seat), 0)
        self.take_key()
        self.frame_sent = time.perf_counter()
        await self.send(game.frame())
        t0 = time.perf_counter()
        late = 0
        for k in range(1, game.steps + 1):
            scheduled = t0 + k * tick_s
            await asyncio.sleep(max(0.0, scheduled - time.perf_counter()))
            if self.closed:
                break
            human, human_ms = self.take_key()
            if watched is not None:
                human, _, _ = watched.take(k - 1)
            agent, missed, lag = seat.take(k - 1)
            game.step(human, agent, missed, human_ms, lag)
            if k < game.steps:
                seat.ask(game.agent_obs(), k)
                if watched is not None:
                    watched.ask(game.seat_obs(game.human_seat), k)
            self.frame_sent = time.perf_counter()
            sent = await self.send(game.frame())
            latency = time.perf_counter() - scheduled
            game.note_latency(latency * 1000)
            late += latency > LATE_SHARE * tick_s
            if not sent:
                break
        return late

    async def watch(self) -> bool:
        """Play the two watched agents against each other once (nothing is stored)."""
        config = self.config
        layout = get_layout(config.layouts[self.watched % len(config.layouts)])
        self.watched += 1
        game = Game(layout, secrets.randbelow(1 << 62), 0, config.steps)
        seats = [
            AgentSeat(a, layout.name, secrets.randbelow(1 << 31), config.limits)
            for a in config.watch
        ]
        try:
            await self.send(
                {
                    "type": "game",
                    "watch": [a.name for a in config.watch],
                    "participant": None,
                    "game": self.watched,
                    "games": self.watched,
                    "seat": -1,
                    "tick_ms": config.tick_s * 1000,
                    "steps": config.steps,
                    "layout": game.layout_message(),
                }
            )
            for seat in seats:
                await asyncio.wrap_future(seat.start())
            await self.ticks(game, seats[1], watched=seats[0])
        finally:
            for seat in seats:
                seat.close()
        errors = [s.error for s in seats if s.error]
        status = "complete" if game.done and not errors else "failed" if errors else "incomplete"
        await self.send({"type": "end", "score": game.score, "status": status,
                         "reason": "; ".join(errors) or None, "game": 0})  # fmt: skip
        return not self.closed


def create_app(config: ServeConfig) -> Starlette:
    """The ASGI app for one study: the page at ``/`` and the game socket at ``/ws``."""
    state: dict = {}

    def authorized(params) -> bool:
        if config.token is None:
            return True
        return hmac.compare_digest(str(params.get("token", "")), config.token)

    async def index(request: Request):
        if not authorized(request.query_params):
            return PlainTextResponse("this server needs ?token=...", status_code=403)
        watch = config.watch is not None
        return HTMLResponse(page.render(config.study, config.tick_s, config.steps, watch))

    async def socket(ws: WebSocket):
        if not authorized(ws.query_params):
            await ws.close(code=1008)
            return
        await ws.accept()
        await _Connection(ws, state["server"]).run()

    @asynccontextmanager
    async def lifespan(app):
        server = _Server(config)
        state["server"] = server
        try:
            yield
        finally:
            if server.store is not None:
                server.store.close()

    return Starlette(
        routes=[Route("/", index), WebSocketRoute("/ws", socket)],
        lifespan=lifespan,
    )
