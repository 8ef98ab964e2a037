"""The counterbalanced order of games a study gives each participant.

A study offers every (agent, layout) pair the agents can play. Participant p (numbered in the
order they first played) plays the pairs in a cyclic Latin-square order: game k is pair
``(p + k) mod n``. Over any n consecutive participants every pair is played equally often at
every position, so "agent A vs agent B with people" is a within-subject comparison free of
order effects. The person's seat alternates from game to game, starting on seat ``(p // n) mod
2``, so that each pair is played from both seats across participants.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Assignment:
    """What one game of a participant is: the agent (its index), the layout, the person's seat."""

    agent: int
    layout: str
    human_seat: int


def study_pairs(agent_layouts: Sequence[Sequence[str]], layouts: Sequence[str]) -> list[tuple]:
    """(agent index, layout) for every agent and every layout it plays, agents first.

    Args:
        agent_layouts: per agent, the layouts it can play.
        layouts: the study's layouts, in order.
    """
    return [(a, lay) for a, plays in enumerate(agent_layouts) for lay in layouts if lay in plays]


def assignment(pairs: Sequence[tuple], participant: int, game: int) -> Assignment:
    """Game `game` (0 first) of participant number `participant` (0 first)."""
    if not pairs:
        raise ValueError("a study needs at least one (agent, layout) pair")
    n = len(pairs)
    agent, layout = pairs[(participant + game) % n]
    return Assignment(agent, layout, (game + participant // n) % 2)
