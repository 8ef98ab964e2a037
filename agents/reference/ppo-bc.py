"""Reference entry PPO_BC (Carroll et al. 2019): a PPO best response to bc-train, the
behaviour-cloned human of the train split. One PPO checkpoint per layout and training seed,
<layout>/ppo-bc.pt (seed 0) and <layout>/ppo-bc-seed<k>.pt, made by

    ahtbench train-reference --layouts <layout> --entries ppo-bc --budget <budget>

with the budget <layout>/ppo-bc.json names. Evaluate it as the bundled leaderboard does: seed 0 is
ranked, seeds 1 and 2 play the proxy human for the paper-style table's mean over seeds:

    ahtbench evaluate agents/reference/ppo-bc.py --name 'PPO_BC'
    ahtbench evaluate agents/reference/ppo-bc.py --agent-seed 1 \
        --name 'PPO_BC seed 1' --partners 'human-proxy/*'
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent
from ahtbench.train.entries import ENTRIES

HERE = Path(__file__).resolve().parent
ENTRY = ENTRIES["ppo-bc"]


def make_agent(layout: str, seed: int = 0) -> PolicyAgent:
    """Training seed `seed` of the entry on `layout` (``--agent-seed`` picks it)."""
    return PolicyAgent.from_checkpoint(HERE / layout / ENTRY.checkpoint_name(seed))
