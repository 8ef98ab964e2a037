"""Any kitchen: random valid layouts, playability checks, and held-out partners built for a layout.

Modules: `check` (is a grid playable, what it offers: reach, passing, the shortest solo
delivery), `generate` (random kitchens that pass `check`, deterministic per seed and version),
`registry` (custom kitchens named by file stem and content hash, kept in the cache so every
process resolves them), `partner_set` (the held-out partner set of a custom kitchen: scripted
families and floors, and self-play partners trained on demand and cached by layout hash).
"""

from ahtbench.kitchens.check import KitchenError, KitchenReport, check, require_playable
from ahtbench.kitchens.generate import GENERATOR_VERSION, generate, parse_size

__all__ = [
    "GENERATOR_VERSION",
    "KitchenError",
    "KitchenReport",
    "check",
    "generate",
    "parse_size",
    "require_playable",
]
