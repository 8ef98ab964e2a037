"""The scripted chef's bias parameters (`ChefConfig`) and sub-task preferences."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from ahtbench.overcooked.engine import Item


class Preference(StrEnum):
    """Which sub-tasks a chef takes on (HSP's scripted policy families plus the full chef)."""

    ALL = "all"
    ONION_ONLY = "onion-only"  # fetch onions and fill pots, nothing else
    DISH_ONLY = "dish-only"  # fetch plates, take soups out of pots, serve
    PUT_ONION_EVERYWHERE = "put-onion-everywhere"  # fetch onions and drop them on random counters
    PUT_DISH_EVERYWHERE = "put-dish-everywhere"  # fetch plates and drop them on random counters


# What a scatterer carries to random counters.
_SCATTERED = {
    Preference.PUT_ONION_EVERYWHERE: int(Item.ONION),
    Preference.PUT_DISH_EVERYWHERE: int(Item.PLATE),
}


@dataclass(frozen=True)
class ChefConfig:
    """Bias parameters of a scripted chef.

    Attributes:
        preference: the sub-tasks it takes on.
        horizon: myopia: only sub-tasks whose target is at most this many steps away are seen;
            with none in sight the chef wanders at random. None sees the whole kitchen.
        anticipate: count onions and plates in an active partner's hands as on their way (so
            the chef fetches what is still missing, and a plate for the pot the partner's onion
            will fill). Myopic chefs do not anticipate.
        patience: consecutive steps blocked by the partner before a random sidestep.
        latency: how many steps late the chef's observations are (set together with the
            `ahtbench.biases.delayed` wrapper). Like a person who knows their reaction time, it
            dead-reckons its own cell and facing from the actions it took since, and does not
            press interact again before the first press can show.
    """

    preference: Preference = Preference.ALL
    horizon: int | None = None
    anticipate: bool = True
    patience: int = 2
    latency: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "preference", Preference(self.preference))
        if self.horizon is not None and self.horizon < 0:
            raise ValueError(f"horizon must be None or at least 0, got {self.horizon}")
        if self.patience < 1:
            raise ValueError(f"patience must be at least 1, got {self.patience}")
        if self.latency < 0:
            raise ValueError(f"latency must be at least 0, got {self.latency}")
