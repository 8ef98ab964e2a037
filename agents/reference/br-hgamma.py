"""Reference entry BR(H_gamma): a PPO best response to the low-discount self-play agents 100-102
(gamma 0.9, 0.95, 0.97). One PPO checkpoint per layout and training seed, <layout>/br-hgamma.pt
(seed 0) and <layout>/br-hgamma-seed<k>.pt, made by

    ahtbench train-reference --layouts <layout> --entries br-hgamma --budget <budget>

with the budget <layout>/br-hgamma.json names. Evaluate it as the bundled leaderboard does: seed 0
is ranked, seeds 1 and 2 play the proxy human for the paper-style table's mean over seeds:

    ahtbench evaluate agents/reference/br-hgamma.py --name 'BR(H_gamma)'
    ahtbench evaluate agents/reference/br-hgamma.py --agent-seed 1 \
        --name 'BR(H_gamma) seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent
from ahtbench.train.entries import ENTRIES

HERE = Path(__file__).resolve().parent
ENTRY = ENTRIES["br-hgamma"]


def make_agent(layout: str, seed: int = 0) -> PolicyAgent:
    """Training seed `seed` of the entry on `layout` (``--agent-seed`` picks it)."""
    return PolicyAgent.from_checkpoint(HERE / layout / ENTRY.checkpoint_name(seed))
