"""Reference entry BR(8): a PPO best response to the train-visible self-play agents 0-7. One PPO
checkpoint per layout and training seed, <layout>/br8.pt (seed 0) and <layout>/br8-seed<k>.pt, made
by

    ahtbench train-reference --layouts <layout> --entries br8 --budget <budget>

with the budget <layout>/br8.json names. Evaluate it as the bundled leaderboard does: seed 0 is
ranked, seeds 1 and 2 play the proxy human for the paper-style table's mean over seeds:

    ahtbench evaluate agents/reference/br8.py --name 'BR(8)'
    ahtbench evaluate agents/reference/br8.py --agent-seed 1 \
        --name 'BR(8) seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent
from ahtbench.train.entries import ENTRIES

HERE = Path(__file__).resolve().parent
ENTRY = ENTRIES["br8"]


def make_agent(layout: str, seed: int = 0) -> PolicyAgent:
    """Training seed `seed` of the entry on `layout` (``--agent-seed`` picks it)."""
    return PolicyAgent.from_checkpoint(HERE / layout / ENTRY.checkpoint_name(seed))
