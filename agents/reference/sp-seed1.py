"""Reference entry SP, training seed 1: <layout>/sp-seed1.pt, made with the
others by `ahtbench train-reference --layouts <layout> --budget full`.

The leaderboard ranks seed 0 (sp.py); the paper-style table averages seeds 0-2 with
the proxy human, so `ahtbench leaderboard --refresh` evaluates this file as

    ahtbench evaluate agents/reference/sp-seed1.py \
        --name 'SP seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "sp-seed1.pt")
