"""Reference entry SP: one PPO checkpoint per layout, <layout>/sp.pt, made by

    ahtbench train-reference --layouts <layout> --entries sp --budget <budget>   # the budget <layout>/sp.json names

Evaluate it as the bundled leaderboard does:

    ahtbench evaluate agents/reference/sp.py --name 'SP'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "sp.pt")
