"""Reference entry BR(32): one PPO checkpoint per layout, <layout>/br32.pt, made by

    ahtbench train-reference --layouts <layout> --entries br32 --budget <budget>   # the budget <layout>/br32.json names

Evaluate it as the bundled leaderboard does:

    ahtbench evaluate agents/reference/br32.py --name 'BR(32)'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "br32.pt")
