"""Classic two-player Overcooked, batched in numpy and identical to JaxMARL 0.2.0."""

from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import HORIZON, Action, Item, State
from ahtbench.overcooked.layouts import LAYOUTS, Layout, LayoutError, get_layout, parse_grid
from ahtbench.overcooked.observe import observe

__all__ = [
    "HORIZON",
    "LAYOUTS",
    "Action",
    "Item",
    "Layout",
    "LayoutError",
    "State",
    "engine",
    "get_layout",
    "observe",
    "parse_grid",
]
