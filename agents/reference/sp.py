"""Reference entry SP: the PPO self-play agent. One PPO checkpoint per layout and training seed,
<layout>/sp.pt (seed 0) and <layout>/sp-seed<k>.pt, made by

    ahtbench train-reference --layouts <layout> --entries sp --budget <budget>

with the budget <layout>/sp.json names. Evaluate it as the bundled leaderboard does: seed 0 is
ranked, seeds 1 and 2 play the proxy human for the paper-style table's mean over seeds:

    ahtbench evaluate agents/reference/sp.py --name 'SP'
    ahtbench evaluate agents/reference/sp.py --agent-seed 1 \
        --name 'SP seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent
from ahtbench.train.entries import ENTRIES

HERE = Path(__file__).resolve().parent
ENTRY = ENTRIES["sp"]


def make_agent(layout: str, seed: int = 0) -> PolicyAgent:
    """Training seed `seed` of the entry on `layout` (``--agent-seed`` picks it)."""
    return PolicyAgent.from_checkpoint(HERE / layout / ENTRY.checkpoint_name(seed))
