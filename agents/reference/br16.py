"""Reference entry BR(16): one PPO checkpoint per layout, <layout>/br16.pt, made by

    ahtbench train-reference --layouts <layout> --entries br16 --budget <budget>   # the budget <layout>/br16.json names

Evaluate it as the bundled leaderboard does:

    ahtbench evaluate agents/reference/br16.py --name 'BR(16)'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "br16.pt")
