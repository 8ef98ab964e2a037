"""A torch MLP policy as a submission: one checkpoint per layout, loaded from checkpoints/.

The bundled checkpoints were made by behaviour-cloning the scripted chef:

    python agents/examples/make_policy_checkpoints.py

A single checkpoint made by a trainer can also be evaluated directly, without a Python file:

    ahtbench evaluate agents/examples/checkpoints/cramped_room.pt

Evaluate this file (all five layouts) with:  ahtbench evaluate agents/examples/torch_policy_agent.py
"""

from pathlib import Path

from ahtbench.nets import PolicyAgent

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"


def make_agent(layout: str) -> PolicyAgent:
    # load_policy (inside from_checkpoint) verifies the manifest's sha256 and network shape.
    return PolicyAgent.from_checkpoint(CHECKPOINTS / f"{layout}.pt")
