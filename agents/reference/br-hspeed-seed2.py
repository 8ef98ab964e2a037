"""Reference entry BR(H_speed), training seed 2: <layout>/br-hspeed-seed2.pt, made with the
others by `ahtbench train-reference --layouts <layout> --budget full`.

The leaderboard ranks seed 0 (br-hspeed.py); the paper-style table averages seeds 0-2 with
the proxy human, so `ahtbench leaderboard --refresh` evaluates this file as

    ahtbench evaluate agents/reference/br-hspeed-seed2.py \
        --name 'BR(H_speed) seed 2' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "br-hspeed-seed2.pt")
