"""Reference entry FCP(8) (Strouse et al. 2021): a PPO best response to the train-visible
self-play agents 0-7, each at its initial policy, its half-return checkpoint and its end. One PPO
checkpoint per layout and training seed, <layout>/fcp.pt (seed 0) and <layout>/fcp-seed<k>.pt, made
by

    ahtbench train-reference --layouts <layout> --entries fcp --budget <budget>

with the budget <layout>/fcp.json names. Evaluate it as the bundled leaderboard does: seed 0 is
ranked, seeds 1 and 2 play the proxy human for the paper-style table's mean over seeds:

    ahtbench evaluate agents/reference/fcp.py --name 'FCP(8)'
    ahtbench evaluate agents/reference/fcp.py --agent-seed 1 \
        --name 'FCP(8) seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent
from ahtbench.train.entries import ENTRIES

HERE = Path(__file__).resolve().parent
ENTRY = ENTRIES["fcp"]


def make_agent(layout: str, seed: int = 0) -> PolicyAgent:
    """Training seed `seed` of the entry on `layout` (``--agent-seed`` picks it)."""
    return PolicyAgent.from_checkpoint(HERE / layout / ENTRY.checkpoint_name(seed))
