"""The scripted chef: a sub-task planner that reads only the observation and walks shortest paths.

Every step the chef decodes its seat's 26-channel observation (`decode`; the layout gives only the
static tiles), picks one target tile per game and walks there by per-layout BFS tables,
interacting once it faces the target. The target is the cheapest useful sub-task:

* empty hands: fetch an onion while pots still miss onions, a plate while a soup cooks or is
  ready (timed to meet the soup), or a soup left on a counter;
* an onion goes into the fullest pot that still takes onions; a plate goes to a ready pot, else
  waits at the cooking pot that will be ready first; a soup goes to a serving spot;
* an item with no use right now goes on the nearest free counter; an item whose use this player
  cannot reach at all (forced_coordination's left side) goes on a counter the partner can reach
  (a hand-off), and a player picks useful items up from counters.

The chef anticipates an active partner: an onion or plate in the partner's hands counts as on its
way (but not from a partner that has not moved for a while, or has carried it for long).

Moving around the partner: the chef plans with tables in which the partner's cell is blocked
(precomputed for every cell, so this stays a table lookup). When both would give way in a
corridor they would both turn back forever, so only one does (the one carrying the less advanced
item); a chef whose only way is through the partner waits a few steps, then walks up to it; and a
chef blocked `patience` times takes a random sidestep. An idle chef next to its partner steps
aside now and then, since it may stand on the one cell the partner needs.

Everything is vectorised over the batch (no Python loop over games); the state kept between
steps is a few (B,) arrays. `ChefConfig` holds the bias parameters (myopic horizon, anticipation,
sub-task preference, known latency) that `ahtbench.biases` builds its chef variants from.

Modules: `config` (ChefConfig, Preference), `scene` (decoding the observation), `tables` (the
per-layout walks), `chef` (ScriptedChef, numpy), and `chef.c` with `native_chef`: the same
decisions game by game in C, built by `ahtbench.native` and used where it builds
(`implementation()` says which runs; the tests compare both over whole episodes).
"""

from ahtbench.scripted.chef import ScriptedChef, implementation
from ahtbench.scripted.config import ChefConfig, Preference
from ahtbench.scripted.scene import Scene, decode
from ahtbench.scripted.tables import ChefTables, chef_tables

__all__ = [
    "ChefConfig",
    "ChefTables",
    "Preference",
    "Scene",
    "ScriptedChef",
    "chef_tables",
    "decode",
    "implementation",
]
