"""Reference entry BR(H_speed, 5 speeds): one PPO checkpoint per layout, <layout>/br-hspeed5.pt:
a best response to self-play agent 0 acting with probability p in {0, 0.25, 0.5, 0.75, 1}
(our wider variant of the seed paper's H_speed prior), made by

    ahtbench train-reference --layouts <layout> --entries br-hspeed5 --budget <budget>   # the budget <layout>/br-hspeed5.json names

Evaluate it as the bundled leaderboard does:

    ahtbench evaluate agents/reference/br-hspeed5.py --name 'BR(H_speed, 5 speeds)'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

HERE = Path(__file__).resolve().parent


def make_agent(layout: str) -> PolicyAgent:
    return PolicyAgent.from_checkpoint(HERE / layout / "br-hspeed5.pt")
