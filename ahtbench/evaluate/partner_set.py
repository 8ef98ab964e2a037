"""The partner registry an evaluation draws its held-out partners from."""

from __future__ import annotations

import fnmatch
import importlib
from collections.abc import Sequence

from ahtbench.errors import UserError
from ahtbench.evaluate.config import DEFAULT_PARTNERS_MODULE, HELD_OUT


class PartnerSet:
    """The partner registry an evaluation draws from, named by module so workers can rebuild it.

    The module provides ``PARTNERS`` (id -> spec with ``id``, ``category``, ``split``,
    ``layout``), ``PARTNER_SET_VERSION`` and ``build(id) -> Agent``, and optionally
    ``fingerprint()`` (a hash of every spec), which `version` includes so that results stored
    against a changed spec are never resumed. ``module:argument`` names the object that the
    module's ``partner_registry(argument)`` returns, with the same attributes (one custom
    kitchen's set: `ahtbench.kitchens.partner_set`).
    """

    def __init__(self, module: str = DEFAULT_PARTNERS_MODULE) -> None:
        self.module_name = module
        name, _, argument = module.partition(":")
        try:
            self.module = importlib.import_module(name)
        except ImportError as err:
            raise UserError(f"cannot import the partner registry {name!r}: {err}") from None
        if argument:
            self.module = self.module.partner_registry(argument)
        self.version = str(self.module.PARTNER_SET_VERSION)
        if callable(getattr(self.module, "fingerprint", None)):
            self.version += f"+{self.module.fingerprint()[:12]}"
        self.specs = dict(self.module.PARTNERS)

    def build(self, partner_id: str):
        return self.module.build(partner_id)

    def held_out(self, layouts: Sequence[str], pattern: str = "*") -> list:
        """Held-out specs on `layouts` whose id matches `pattern`, sorted by layout then id.

        Raises:
            UserError: no held-out partner matches.
        """
        chosen = sorted(
            (
                s
                for s in self.specs.values()
                if s.split == HELD_OUT
                and s.layout in layouts
                and fnmatch.fnmatchcase(s.id, pattern)
            ),
            key=lambda s: (layouts.index(s.layout), s.id),
        )
        if not chosen:
            raise UserError(
                f"no held-out partner on {', '.join(layouts)} matches {pattern!r}; "
                "see `ahtbench partners list --split held-out`"
            )
        return chosen
