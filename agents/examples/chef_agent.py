"""The scripted chef as a submission: a planner that reads only the observation.

The chef is also ahtbench's built-in reference entry, so with the default seed and episodes this
submission reproduces the reference returns exactly (normalized score 1 wherever the chef is the
best reference).

Evaluate it with:  ahtbench evaluate agents/examples/chef_agent.py
"""

from ahtbench.scripted import ScriptedChef


def make_agent(layout: str) -> ScriptedChef:
    return ScriptedChef(layout)
