"""Reference entry BR(32), training seed 1: <layout>/br32-seed1.pt, made with the
others by `ahtbench train-reference --layouts <layout> --budget full`.

The leaderboard ranks seed 0 (br32.py); the paper-style table averages seeds 0-2 with
the proxy human, so `ahtbench leaderboard --refresh` evaluates this file as

    ahtbench evaluate agents/reference/br32-seed1.py \
        --name 'BR(32) seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "br32-seed1.pt")
