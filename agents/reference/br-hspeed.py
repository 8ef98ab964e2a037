"""Reference entry BR(H_speed), the seed paper's recipe: one PPO checkpoint per layout,
<layout>/br-hspeed.pt: a best response to self-play agent 0 acting with probability p = 1 or
p = 0, made by

    ahtbench train-reference --layouts <layout> --entries br-hspeed --budget <budget>   # the budget <layout>/br-hspeed.json names

Evaluate it as the bundled leaderboard does:

    ahtbench evaluate agents/reference/br-hspeed.py --name 'BR(H_speed)'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "br-hspeed.pt")
