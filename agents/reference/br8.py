"""Reference entry BR(8): one PPO checkpoint per layout, <layout>/br8.pt, made by

    ahtbench train-reference --layouts <layout> --entries br8 --budget <budget>   # the budget <layout>/br8.json names

Evaluate it as the bundled leaderboard does:

    ahtbench evaluate agents/reference/br8.py --name 'BR(8)'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "br8.pt")
