"""Reference entry BR(H_speed): the seed paper's recipe, a PPO best response to self-play agent 0
acting with probability p = 1 or p = 0. One PPO checkpoint per layout and training seed,
<layout>/br-hspeed.pt (seed 0) and <layout>/br-hspeed-seed<k>.pt, made by

    ahtbench train-reference --layouts <layout> --entries br-hspeed --budget <budget>

with the budget <layout>/br-hspeed.json names. Evaluate it as the bundled leaderboard does: seed 0
is ranked, seeds 1 and 2 play the proxy human for the paper-style table's mean over seeds:

    ahtbench evaluate agents/reference/br-hspeed.py --name 'BR(H_speed)'
    ahtbench evaluate agents/reference/br-hspeed.py --agent-seed 1 \
        --name 'BR(H_speed) seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent
from ahtbench.train.entries import ENTRIES

HERE = Path(__file__).resolve().parent
ENTRY = ENTRIES["br-hspeed"]


def make_agent(layout: str, seed: int = 0) -> PolicyAgent:
    """Training seed `seed` of the entry on `layout` (``--agent-seed`` picks it)."""
    return PolicyAgent.from_checkpoint(HERE / layout / ENTRY.checkpoint_name(seed))
