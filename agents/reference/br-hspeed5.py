"""Reference entry BR(H_speed, 5 speeds): a PPO best response to self-play agent 0 acting with
probability p in {0, 0.25, 0.5, 0.75, 1} (our wider variant of the seed paper's H_speed prior). One
PPO checkpoint per layout and training seed, <layout>/br-hspeed5.pt (seed 0) and
<layout>/br-hspeed5-seed<k>.pt, made by

    ahtbench train-reference --layouts <layout> --entries br-hspeed5 --budget <budget>

with the budget <layout>/br-hspeed5.json names. Evaluate it as the bundled leaderboard does: seed 0
is ranked, seeds 1 and 2 play the proxy human for the paper-style table's mean over seeds:

    ahtbench evaluate agents/reference/br-hspeed5.py --name 'BR(H_speed, 5 speeds)'
    ahtbench evaluate agents/reference/br-hspeed5.py --agent-seed 1 \
        --name 'BR(H_speed, 5 speeds) seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent
from ahtbench.train.entries import ENTRIES

HERE = Path(__file__).resolve().parent
ENTRY = ENTRIES["br-hspeed5"]


def make_agent(layout: str, seed: int = 0) -> PolicyAgent:
    """Training seed `seed` of the entry on `layout` (``--agent-seed`` picks it)."""
    return PolicyAgent.from_checkpoint(HERE / layout / ENTRY.checkpoint_name(seed))
