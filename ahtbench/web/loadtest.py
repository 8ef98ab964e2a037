"""Simulated participants over websockets: the load test of `ahtbench serve` and its figures.

    python -m ahtbench.web.loadtest --clients 20 --games 10 --steps 10

starts ``ahtbench serve`` on a free loopback port (default tick, agent ``random``), lets every
client play its games at once (pressing a random key on most frames), samples the server's
resident memory, and reports from the results file what the server recorded: late ticks, the
p50/p99 tick latency (scheduled tick to frame sent), and the memory after the first round of
games and at the end. Games are shorter than 400 steps (``--steps``) only so that 10 games per
client fit in a test; the per-tick work does not depend on the game's length.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import re
import sqlite3
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ahtbench.web.game import DEFAULT_TICK_S, LATE_SHARE, percentile

_URL = re.compile(r"http://([^/ ]+)/(\S*)")


def start_server(db: str | Path, *options: str, timeout: float = 120.0):
    """Start ``ahtbench serve --port 0`` on loopback; returns (process, "host:port").

    Raises:
        RuntimeError: the server exited or printed no address within `timeout` seconds.
    """
    cmd = [sys.executable, "-m", "ahtbench", "serve", "--port", "0", "--db", str(db), *options]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    deadline = time.monotonic() + timeout
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    while time.monotonic() < deadline:
        if sel.select(timeout=0.2):
            line = proc.stdout.readline()
            match = _URL.search(line)
            if match:
                return proc, match.group(1)
            if not line:
                break
        if proc.poll() is not None:
            break
    proc.kill()
    raise RuntimeError(f"ahtbench serve did not start: {proc.stderr.read()[-2000:]}")


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def resident_mib(pid: int) -> float:
    """Resident memory of a process in MiB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


async def play_client(
    address: str, games: int, seed: int, key_share: float = 0.7, on_end=lambda message: None
) -> list[dict]:
    """One participant: plays `games` games, pressing a random key on `key_share` of frames.

    Returns:
        the server's ``end`` message of every game (`on_end` is called with each as it comes).
    """
    import websockets

    rng = random.Random(seed)
    ends = []
    async with websockets.connect(f"ws://{address}/ws", max_size=None) as ws:
        participant = None
        for _ in range(games):
            await ws.send(json.dumps({"type": "start", "participant": participant}))
            while True:
                message = json.loads(await ws.recv())
                if message["type"] == "game":
                    participant = message["participant"]
                elif message["type"] == "frame" and rng.random() < key_share:
                    await ws.send(json.dumps({"type": "action", "action": rng.randrange(6)}))
                elif message["type"] in ("end", "finished"):
                    ends.append(message)
                    on_end(message)
                    break
    return ends


@dataclass(frozen=True)
class LoadReport:
    """What the server recorded during a load test."""

    clients: int
    games: int
    complete: int
    ticks: int
    late: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    rss_first_mib: float
    rss_end_mib: float
    wall_s: float

    @property
    def late_share(self) -> float:
        return self.late / self.ticks if self.ticks else 0.0

    def lines(self) -> list[str]:
        return [
            f"{self.clients} clients x {self.games} games: {self.complete} complete, "
            f"{self.ticks} ticks in {self.wall_s:.1f} s",
            f"late ticks: {self.late} ({100 * self.late_share:.2f}%)",
            f"tick latency p50 {self.p50_ms:.2f} ms, p99 {self.p99_ms:.2f} ms, "
            f"max {self.max_ms:.2f} ms",
            f"server memory: {self.rss_first_mib:.1f} MiB after the first round, "
            f"{self.rss_end_mib:.1f} MiB at the end",
        ]


async def _load(address: str, pid: int, clients: int, games: int) -> tuple[list, float, float]:
    """All clients at once; the server's memory after the first `clients` games and at the end."""
    rss_after: list[float] = []

    def on_end(message: dict) -> None:
        rss_after.append(resident_mib(pid))

    results = await asyncio.gather(
        *(play_client(address, games, seed=i, on_end=on_end) for i in range(clients))
    )
    first = rss_after[min(clients, len(rss_after)) - 1]
    return [e for r in results for e in r], first, resident_mib(pid)


def run_load_test(
    db: str | Path,
    clients: int = 20,
    games: int = 10,
    steps: int = 10,
    tick_s: float = DEFAULT_TICK_S,
) -> LoadReport:
    """Start a server, play `clients` x `games` games at once, and report what it recorded."""
    proc, address = start_server(
        db,
        "--agents",
        "random",
        "--steps",
        str(steps),
        "--fps",
        repr(1.0 / tick_s),
        "--games",
        str(games),
        "--study",
        "load",
    )
    try:
        start = time.perf_counter()
        ends, rss_first, rss_end = asyncio.run(_load(address, proc.pid, clients, games))
        wall = time.perf_counter() - start
    finally:
        stop_server(proc)
    db_conn = sqlite3.connect(db)
    try:
        latencies = [
            row[0]
            for row in db_conn.execute(
                "SELECT s.latency_ms FROM human_steps s JOIN human_games g ON s.game_id = g.id "
                "WHERE g.study = 'load'"
            )
        ]
    finally:
        db_conn.close()
    late_ms = LATE_SHARE * tick_s * 1000
    return LoadReport(
        clients=clients,
        games=len(ends),
        complete=sum(e.get("status") == "complete" for e in ends),
        ticks=len(latencies),
        late=sum(ms > late_ms for ms in latencies),
        p50_ms=percentile(latencies, 50),
        p99_ms=percentile(latencies, 99),
        max_ms=max(latencies, default=float("nan")),
        rss_first_mib=rss_first,
        rss_end_mib=rss_end,
        wall_s=wall,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=20)
    parser.add_argument("--games", type=int, default=10, help="games per client")
    parser.add_argument("--steps", type=int, default=10, help="steps per game")
    parser.add_argument("--db", default=None, help="results file (default: a temporary one)")
    args = parser.parse_args(argv)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        db = args.db or os.path.join(tmp, "load.sqlite")
        report = run_load_test(db, args.clients, args.games, args.steps)
    print("\n".join(report.lines()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
