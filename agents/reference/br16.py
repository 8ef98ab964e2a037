"""Reference entry BR(16): a PPO best response to the train-visible self-play agents 0-15. One PPO
checkpoint per layout and training seed, <layout>/br16.pt (seed 0) and <layout>/br16-seed<k>.pt,
made by

    ahtbench train-reference --layouts <layout> --entries br16 --budget <budget>

with the budget <layout>/br16.json names. Evaluate it as the bundled leaderboard does: seed 0 is
ranked, seeds 1 and 2 play the proxy human for the paper-style table's mean over seeds:

    ahtbench evaluate agents/reference/br16.py --name 'BR(16)'
    ahtbench evaluate agents/reference/br16.py --agent-seed 1 \
        --name 'BR(16) seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent
from ahtbench.train.entries import ENTRIES

HERE = Path(__file__).resolve().parent
ENTRY = ENTRIES["br16"]


def make_agent(layout: str, seed: int = 0) -> PolicyAgent:
    """Training seed `seed` of the entry on `layout` (``--agent-seed`` picks it)."""
    return PolicyAgent.from_checkpoint(HERE / layout / ENTRY.checkpoint_name(seed))
