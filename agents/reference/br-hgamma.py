"""Reference entry BR(H_gamma): one PPO checkpoint per layout, <layout>/br-hgamma.pt, made by

    ahtbench train-reference --layouts <layout> --entries br-hgamma --budget <budget>   # the budget <layout>/br-hgamma.json names

Evaluate it as the bundled leaderboard does:

    ahtbench evaluate agents/reference/br-hgamma.py --name 'BR(H_gamma)'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "br-hgamma.pt")
