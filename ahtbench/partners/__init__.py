"""The partners an agent is scored with: the registry of frozen, versioned specs (`registry`),
the human-bias wrappers and chef variants it builds them from (`biases`), and the player of the
behaviour-cloned partners (`bc`).

``ahtbench.partners`` is the registry's interface: `PartnerSet` imports a registry module by
name (``--registry MODULE``) and this package is the default one, so the registry's names are
importable from here. The scripted planner the chef partners run is `ahtbench.scripted`; the BC
nets are trained by `ahtbench.train.bc`.
"""

from ahtbench.partners.registry import (
    CROSSPLAY_COLUMNS,
    PARTNER_SET_VERSION,
    PARTNERS,
    REGISTRY,
    REPO_ROOT,
    SELF_PLAY_INDEX,
    AssetError,
    Category,
    HeldOutPartnerError,
    PartnerError,
    PartnerRegistry,
    PartnerSpec,
    Split,
    asset_spec,
    build,
    crossplay,
    fingerprint,
    get_spec,
    load_for_training,
    register,
    scripted_spec,
    select,
    spec_from_dict,
    verify_asset,
)

__all__ = [
    "CROSSPLAY_COLUMNS",
    "PARTNER_SET_VERSION",
    "PARTNERS",
    "REGISTRY",
    "REPO_ROOT",
    "SELF_PLAY_INDEX",
    "AssetError",
    "Category",
    "HeldOutPartnerError",
    "PartnerError",
    "PartnerRegistry",
    "PartnerSpec",
    "Split",
    "asset_spec",
    "build",
    "crossplay",
    "fingerprint",
    "get_spec",
    "load_for_training",
    "register",
    "scripted_spec",
    "select",
    "spec_from_dict",
    "verify_asset",
]
