"""The partner registry: versioned, frozen specs of every partner an agent is scored with.

A partner id is ``<family>/<layout>-v<N>`` (``chef-slowed-0.5/cramped_room-v1``). Each
`PartnerSpec` names its category (what kind of human-likeness it stands for), its split
(``train-visible``: trainers may use it; ``held-out``: only the evaluator may), a lazy factory
``"module:attr"`` called as ``factory(layout, **params)``, and for partners backed by a file
(weights) the file's path and pinned sha256, verified before every build.

`PARTNERS` is a read-only, id-sorted view of the default registry. Built-in partners are
registered at the bottom of this module, so the partner set is the same in every process; add new
ones there (`scripted_spec`, `asset_spec`) and bump `PARTNER_SET_VERSION`, which the evaluator
stores with every result. Trainers must load partners through `load_for_training`, which refuses
held-out ids.
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import json
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from enum import StrEnum
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from ahtbench.agent import Agent
from ahtbench.backends import LOCAL, BackendChoice, map_in_order
from ahtbench.errors import UserError
from ahtbench.hashing import sha256_file
from ahtbench.overcooked.engine import DELIVERY_REWARD
from ahtbench.overcooked.layouts import LAYOUTS, registered_kitchen

if TYPE_CHECKING:
    import pandas

# Bump whenever a spec is added, removed or changed; tests pin the registry's fingerprint to it.
PARTNER_SET_VERSION = "3"

_ID = re.compile(r"^(?P<family>[a-z0-9][a-z0-9.\-]*)/(?P<layout>[a-z0-9_]+)-v(?P<version>[0-9]+)$")
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


class Category(StrEnum):
    """What a partner stands for."""

    HUMAN_PROXY = "human-proxy"  # behaviour-cloned on human play
    SLOWED = "slowed"  # acts only part of the time (speed prior)
    DELAYED = "delayed"  # reacts to old observations (reaction latency)
    MYOPIC = "myopic"  # plans only a few steps ahead (time discounting)
    BIASED = "biased"  # scripted planners with sub-task preferences or noise (HSP's families)
    SELF_PLAY = "self-play"  # trained agents of seeds no trainer sees
    FLOOR = "floor"  # idle and random: the bottom of every ranking


class Split(StrEnum):
    """Who may use a partner."""

    TRAIN_VISIBLE = "train-visible"
    HELD_OUT = "held-out"


class PartnerError(UserError, LookupError):
    """An id that names no registered partner; the message suggests the right one."""


class HeldOutPartnerError(UserError, PermissionError):
    """A trainer asked for a partner that is reserved for evaluation."""


class AssetError(UserError):
    """A partner's asset file is missing or differs from the sha256 its spec pins."""


def _frozen_params(params: Mapping[str, Any] | Iterable[tuple[str, Any]]) -> tuple:
    pairs = params.items() if isinstance(params, Mapping) else params
    out = tuple(sorted(((str(k), v) for k, v in pairs), key=lambda kv: kv[0]))
    names = [k for k, _ in out]
    if len(set(names)) != len(names):
        raise ValueError(f"partner params name a parameter twice: {names}")
    for k, v in out:
        if not isinstance(v, str | int | float | bool | type(None)):
            raise ValueError(f"partner param {k}={v!r} must be a str, number, bool or None")
    return out


@dataclass(frozen=True)
class PartnerSpec:
    """One partner, frozen. Build it with `build(spec.id)` (or `spec.make()`).

    Attributes:
        id: ``<family>/<layout>-v<N>``.
        category: a `Category`.
        split: a `Split`.
        layout: the layout name (a key of `LAYOUTS`, or a registered custom kitchen's name,
            see `ahtbench.kitchens`); must match the id.
        factory: ``"module:attr"`` of a callable ``factory(layout, **params) -> Agent``.
        params: the factory's keyword arguments (bias parameters; for an asset-backed partner
            also whatever locates its file), as sorted (name, value) pairs; a mapping is
            accepted and frozen. Values are plain scalars so a spec is hashable and serialisable.
        asset: path of the partner's file (weights), relative to the repository root or
            absolute; None for scripted partners.
        sha256: the asset's pinned sha256 (hex), required with an asset, checked on build.
        description: one line for `ahtbench partners list`.
    """

    id: str
    category: Category
    split: Split
    layout: str
    factory: str
    params: tuple = ()
    asset: str | None = None
    sha256: str | None = None
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        match = _ID.match(self.id)
        if not match:
            raise ValueError(
                f"partner id {self.id!r} is not <family>/<layout>-v<N>, e.g. "
                "'chef-slowed-0.5/cramped_room-v1'"
            )
        if match["layout"] != self.layout:
            raise ValueError(
                f"partner id {self.id!r} names layout {match['layout']!r} but the "
                f"spec's layout is {self.layout!r}"
            )
        if self.layout not in LAYOUTS and registered_kitchen(self.layout) is None:
            raise ValueError(f"partner {self.id!r}: unknown layout {self.layout!r}")
        for name, kind in (("category", Category), ("split", Split)):
            value = getattr(self, name)
            if value not in {k.value for k in kind}:
                raise ValueError(
                    f"partner {self.id!r}: {name} {value!r} is not one of "
                    f"{', '.join(k.value for k in kind)}"
                )
            object.__setattr__(self, name, kind(value))
        object.__setattr__(self, "params", _frozen_params(self.params))
        if self.factory.count(":") != 1:
            raise ValueError(f"partner {self.id!r}: factory {self.factory!r} is not 'module:attr'")
        if (self.asset is None) != (self.sha256 is None):
            raise ValueError(f"partner {self.id!r}: give both asset and sha256, or neither")
        if self.sha256 is not None and not _SHA256.match(self.sha256):
            raise ValueError(f"partner {self.id!r}: sha256 must be 64 lowercase hex digits")

    @property
    def family(self) -> str:
        return _ID.match(self.id)["family"]

    @property
    def version(self) -> int:
        return int(_ID.match(self.id)["version"])

    @property
    def name(self) -> str:
        """The id without its version: ``<family>/<layout>``."""
        return self.id.rsplit("-v", 1)[0]

    @property
    def held_out(self) -> bool:
        return self.split == Split.HELD_OUT

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain JSON-ready values (params as a dict)."""
        d = asdict(self)
        d["category"], d["split"] = str(self.category), str(self.split)
        d["params"] = dict(self.params)
        return d

    def make(self) -> Agent:
        """Resolve the factory and build the agent, verifying the asset's sha256 first."""
        factory = _resolve(self.factory, self.id)
        if self.asset is not None:
            verify_asset(self)
        agent = factory(self.layout, **dict(self.params))
        if not isinstance(agent, Agent):
            raise TypeError(
                f"partner {self.id!r}: factory {self.factory} returned "
                f"{type(agent).__name__}, which has no reset(n_games, seed) and "
                "act(obs)"
            )
        return agent


def _resolve(target: str, who: str):
    module, attr = target.split(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise UserError(f"partner {who!r}: cannot load its factory {target!r} ({err})") from None


REPO_ROOT = Path(__file__).resolve().parents[2]  # relative asset paths start here


def verify_asset(spec: PartnerSpec) -> Path:
    """The asset's resolved path, after checking that its sha256 is the pinned one.

    Raises:
        AssetError: the file is missing or its content differs from the spec's sha256.
    """
    path = Path(spec.asset)
    if not path.is_absolute():
        path = REPO_ROOT / path
    if not path.is_file():
        raise AssetError(
            f"partner {spec.id!r} needs its asset {str(path)!r}, which is missing; "
            "restore it from the repository (git checkout or git lfs pull)"
        )
    actual = sha256_file(path)
    if actual != spec.sha256:
        raise AssetError(
            f"partner {spec.id!r}: asset {str(path)!r} has sha256 {actual[:12]}... "
            f"but the registry pins {spec.sha256[:12]}...; restore the original "
            "file, or register the new one under a new version"
        )
    return path


class PartnerRegistry:
    """Partner specs by id. `specs` is a read-only, id-sorted view; `register` adds to it."""

    def __init__(self) -> None:
        self._specs: dict[str, PartnerSpec] = {}
        self.specs: MappingProxyType[str, PartnerSpec] = MappingProxyType(self._specs)

    def register(self, spec: PartnerSpec) -> PartnerSpec:
        """Add a spec. Raises ValueError for an id that is already registered."""
        if spec.id in self._specs:
            raise ValueError(
                f"partner {spec.id!r} is already registered; register a changed "
                f"partner under a new version (-v{spec.version + 1})"
            )
        items = sorted([*self._specs.items(), (spec.id, spec)])
        self._specs.clear()
        self._specs.update(items)
        return spec

    def get_spec(self, partner_id: str) -> PartnerSpec:
        """The spec of an id.

        Raises:
            PartnerError: unknown id (says the closest ones), an outdated or future version
                (says the current one), or an id without a version.
        """
        if partner_id in self._specs:
            return self._specs[partner_id]
        match = _ID.match(partner_id)
        name = partner_id.rsplit("-v", 1)[0] if match else partner_id
        versions = sorted((s.version, s.id) for s in self._specs.values() if s.name == name)
        if versions:
            latest = versions[-1][1]
            if not match:
                raise PartnerError(f"partner id {partner_id!r} has no version: use {latest!r}")
            if int(match["version"]) < versions[-1][0]:
                raise PartnerError(f"partner {partner_id!r} is outdated: use {latest!r}")
            raise PartnerError(
                f"partner {partner_id!r} does not exist yet: the current version is {latest!r}"
            )
        close = difflib.get_close_matches(partner_id, list(self._specs), n=3, cutoff=0.6)
        hint = f"did you mean {' or '.join(map(repr, close))}? " if close else ""
        raise PartnerError(
            f"unknown partner {partner_id!r}: {hint}`ahtbench partners list` shows them all"
        )

    def build(self, partner_id: str) -> Agent:
        """A fresh agent for a partner id (the evaluator's loader; any split)."""
        return self.get_spec(partner_id).make()

    def load_for_training(self, partner_id: str) -> Agent:
        """A fresh agent for a train-visible partner: the only loader trainers may use.

        Raises:
            HeldOutPartnerError: the partner is held out for evaluation.
        """
        spec = self.get_spec(partner_id)
        if spec.held_out:
            raise HeldOutPartnerError(
                f"partner {partner_id!r} is held out for evaluation and may not be used in "
                "training; pick a train-visible one (`ahtbench partners list --split "
                "train-visible`)"
            )
        return spec.make()

    def select(
        self,
        layout: str | None = None,
        split: Split | str | None = None,
        category: Category | str | None = None,
    ) -> tuple[PartnerSpec, ...]:
        """Specs matching every given filter, sorted by id."""
        split = Split(split) if split is not None else None
        category = Category(category) if category is not None else None
        return tuple(
            s
            for s in self._specs.values()
            if (layout is None or s.layout == layout)
            and (split is None or s.split == split)
            and (category is None or s.category == category)
        )

    def fingerprint(self) -> str:
        """sha256 of every spec's content (descriptions aside): changes whenever a partner does."""
        specs = [
            {k: v for k, v in s.to_dict().items() if k != "description"}
            for s in self._specs.values()
        ]
        text = json.dumps(specs, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def scripted_spec(
    family: str,
    layout: str,
    category: Category | str,
    split: Split | str,
    factory: str = "ahtbench.biases:chef",
    version: int = 1,
    description: str = "",
    **params: Any,
) -> PartnerSpec:
    """A spec for a partner built from code alone (no asset)."""
    return PartnerSpec(
        id=f"{family}/{layout}-v{version}",
        category=category,
        split=split,
        layout=layout,
        factory=factory,
        params=params,
        description=description,
    )


def asset_spec(
    family: str,
    layout: str,
    category: Category | str,
    split: Split | str,
    factory: str,
    asset: str,
    sha256: str,
    version: int = 1,
    description: str = "",
    **params: Any,
) -> PartnerSpec:
    """A spec for a partner backed by a file (e.g. behaviour-cloned weights), pinned by sha256.

    Example (pin the hash with `sha256_file`; the factory locates the file through its params)::

        asset_spec("human-proxy", "cramped_room", Category.HUMAN_PROXY, Split.HELD_OUT,
                   factory="ahtbench.train.bc:bc_partner",
                   asset="partners/bc/human-proxy/cramped_room-v1.pt", sha256="...",
                   checkpoint="partners/bc/human-proxy/cramped_room-v1.pt")
    """
    spec = scripted_spec(
        family,
        layout,
        category,
        split,
        factory=factory,
        version=version,
        description=description,
        **params,
    )
    return replace(spec, asset=asset, sha256=sha256)


def spec_from_dict(d: Mapping[str, Any]) -> PartnerSpec:
    """A spec from plain values (as `PartnerSpec.to_dict` writes them); ``asset_sha256`` is
    accepted for ``sha256``."""
    d = dict(d)
    if "asset_sha256" in d:
        d["sha256"] = d.pop("asset_sha256")
    return PartnerSpec(**d)


# --- the partners' own cross-play (a sanity check of the set) ------------------------------------

CROSSPLAY_COLUMNS = ("layout", "seat0", "seat1", "episodes", "seed", "mean", "ci95", "std", "soups")


def crossplay(
    layout: str,
    partner_ids: Sequence[str],
    episodes: int = 10,
    seed: int = 0,
    on_pair: Callable[[str, str], None] | None = None,
    registry: PartnerRegistry | None = None,
    backend: BackendChoice = LOCAL,
    workers: int = 1,
) -> pandas.DataFrame:
    """Every partner with every partner (itself included) on one layout, in both seats.

    Every ordered pair plays the same `episodes` games (same seed), so differences between
    pairs are not game luck.

    Args:
        layout: the layout all partners must play.
        partner_ids: ids of partners on that layout.
        episodes: games per ordered pair.
        seed: the game seed of every pair.
        on_pair: called with (seat0 id, seat1 id) after each pair (progress bars).
        registry: where the ids are looked up (default: the built-in registry).
        backend: where the pairs are played (`ahtbench.backends`), one task per ordered pair.
        workers: local processes, or the CPUs of a Ray instance started for this call.

    Returns:
        One row per ordered pair (len(partner_ids) ** 2 rows), columns `CROSSPLAY_COLUMNS`:
        mean return, half-width of its normal 95% interval (1.96 standard errors), standard
        deviation (ddof=1) and mean soups.
    """
    import pandas  # only here: importing the registry should stay cheap

    registry = registry or REGISTRY
    specs = [registry.get_spec(i) for i in partner_ids]
    for spec in specs:
        if spec.layout != layout:
            raise UserError(f"partner {spec.id!r} plays {spec.layout}, not {layout}")
    rows = []
    pairs = [(a.id, b.id) for a in specs for b in specs]
    shipped = None if registry is REGISTRY else registry  # workers import the built-in one
    calls = [(layout, a, b, episodes, seed, shipped) for a, b in pairs]
    results = map_in_order(backend, workers, _crossplay_returns, calls)
    for (a, b), returns in zip(pairs, results, strict=True):
        std = float(returns.std(ddof=1)) if episodes > 1 else 0.0
        rows.append(
            (
                layout,
                a,
                b,
                episodes,
                seed,
                float(returns.mean()),
                1.96 * std / np.sqrt(episodes),
                std,
                float(returns.mean()) / DELIVERY_REWARD,
            )
        )
        if on_pair:
            on_pair(a, b)
    return pandas.DataFrame(rows, columns=list(CROSSPLAY_COLUMNS))


def _crossplay_returns(
    layout: str, seat0: str, seat1: str, episodes: int, seed: int, registry=None
) -> np.ndarray:
    """One ordered pair's returns, shape (episodes,): a top-level function, so that a
    backend's worker can run it."""
    from ahtbench.rollout import play

    registry = registry or REGISTRY
    a, b = registry.get_spec(seat0), registry.get_spec(seat1)
    return play(layout, a.make(), b.make(), episodes, seed).returns


REGISTRY = PartnerRegistry()
PARTNERS = REGISTRY.specs
register = REGISTRY.register
get_spec = REGISTRY.get_spec
build = REGISTRY.build
load_for_training = REGISTRY.load_for_training
select = REGISTRY.select
fingerprint = REGISTRY.fingerprint


# --- the built-in scripted partners, on every layout ------------------------------------------

_HELD, _TRAIN = Split.HELD_OUT, Split.TRAIN_VISIBLE

# (family, category, split, params, description). The train-visible variants differ from every
# held-out one in their parameters; no myopic one is train-visible, since in the small kitchens
# any horizon of 4 or more sees everything and would behave exactly like chef-myopic-4.
# fmt: off
SCRIPTED_FAMILIES = (
    ("chef", Category.BIASED, _HELD, {}, "the full scripted chef, unbiased"),
    ("chef-slowed-0.5", Category.SLOWED, _HELD, {"p_act": 0.5}, "chef acting half the time"),
    ("chef-slowed-0.25", Category.SLOWED, _HELD, {"p_act": 0.25},
     "chef acting a quarter of the time"),
    ("chef-delayed-3", Category.DELAYED, _HELD, {"delay": 3}, "chef seeing 3 steps late"),
    ("chef-delayed-6", Category.DELAYED, _HELD, {"delay": 6}, "chef seeing 6 steps late"),
    ("chef-myopic-2", Category.MYOPIC, _HELD, {"horizon": 2},
     "chef seeing sub-tasks within 2 steps, no anticipation"),
    ("chef-myopic-4", Category.MYOPIC, _HELD, {"horizon": 4},
     "chef seeing sub-tasks within 4 steps, no anticipation"),
    ("chef-onion-only", Category.BIASED, _HELD, {"preference": "onion-only"},
     "only fetches onions and fills pots"),
    ("chef-dish-only", Category.BIASED, _HELD, {"preference": "dish-only"},
     "only fetches plates, plates soups and serves"),
    ("chef-put-onion-everywhere", Category.BIASED, _HELD,
     {"preference": "put-onion-everywhere"}, "puts onions on random counters"),
    ("chef-put-dish-everywhere", Category.BIASED, _HELD,
     {"preference": "put-dish-everywhere"}, "puts plates on random counters"),
    ("chef-noisy-0.3", Category.BIASED, _HELD, {"epsilon": 0.3},
     "chef acting at random 30% of the time"),
    ("chef-slowed-0.75", Category.SLOWED, _TRAIN, {"p_act": 0.75},
     "chef acting three quarters of the time"),
    ("chef-delayed-1", Category.DELAYED, _TRAIN, {"delay": 1}, "chef seeing 1 step late"),
    ("chef-noisy-0.1", Category.BIASED, _TRAIN, {"epsilon": 0.1},
     "chef acting at random 10% of the time"),
)
# fmt: on
FLOOR_FAMILIES = (
    ("idle", "ahtbench.agent:IdleAgent", "always stays"),
    ("random", "ahtbench.agent:RandomAgent", "uniformly random actions"),
)

for _layout in LAYOUTS:
    for _family, _category, _split, _params, _text in SCRIPTED_FAMILIES:
        register(scripted_spec(_family, _layout, _category, _split, description=_text, **_params))
    for _family, _factory, _text in FLOOR_FAMILIES:
        register(
            scripted_spec(
                _family, _layout, Category.FLOOR, _HELD, factory=_factory, description=_text
            )
        )


# --- behaviour-cloned partners on the human data (ahtbench.train.bc) --------------------------
# bc-train/<layout>-v1: BC on the human train split, for trainers; human-proxy/<layout>-v1: BC on
# the human test split, held out. Rebuilt by `ahtbench train-partners bc`; the pins are the
# file_sha256 of each checkpoint's manifest (partners/bc/<family>/<layout>-v1.json).
_BC_SHA256 = {
    (
        "bc-train",
        "cramped_room",
    ): "d86980fd8fa5f252c10b551e76e63438e4ee7d39f4448b280b6a19cb901d8bdf",
    (
        "bc-train",
        "asymmetric_advantages",
    ): "d3ba59ee22239063c8488a1377571595d691339195e5f69cfa701a182c58d2ca",
    (
        "bc-train",
        "coordination_ring",
    ): "86120490deecced2029fbc24cec0a74553ffdb75d9d66f7b8cb8c7d2f112eaf7",
    (
        "bc-train",
        "forced_coordination",
    ): "a1ec9d73629f977d64458822e0dfb75715c24d54fa0c293afbeb20e31b14858c",
    (
        "bc-train",
        "counter_circuit",
    ): "ca7045efa5dc081ad856a55197865394bc3ebc1a86a8f09497cb16896a4e0f29",
    (
        "human-proxy",
        "cramped_room",
    ): "18d96c1bd4bc8e4f763bc94015d5942a42b84bb4519ad696a1a9380f895986eb",
    (
        "human-proxy",
        "asymmetric_advantages",
    ): "bd0cb8a7692140440cc635b317c4ea4b88ccdd922b710bddfe503e59e1432dbd",
    (
        "human-proxy",
        "coordination_ring",
    ): "39ab9a2a668ea300806bea67c2388da67d5ed731ea3b1cfa412edda91849a5a0",
    (
        "human-proxy",
        "forced_coordination",
    ): "adb8311d0f2c340e46e330d146e16af40772a3a5e1b1699b2befa8486f0049cd",
    (
        "human-proxy",
        "counter_circuit",
    ): "ee9164cef5bd9ab729093c2a1dc6486da057c2ed97721c04db49ea5c1f9d7c86",
}
_BC_FAMILIES = (
    ("bc-train", _TRAIN, "behaviour-cloned on the human train split (Carroll et al. 2019)"),
    ("human-proxy", _HELD, "proxy human: behaviour-cloned on the held-out human test split"),
)

for _layout in LAYOUTS:
    for _family, _split, _text in _BC_FAMILIES:
        _asset = f"partners/bc/{_family}/{_layout}-v1.pt"
        register(
            asset_spec(
                _family,
                _layout,
                Category.HUMAN_PROXY,
                _split,
                factory="ahtbench.train.bc:bc_partner",
                asset=_asset,
                sha256=_BC_SHA256[_family, _layout],
                description=_text,
                checkpoint=_asset,
            )
        )


# --- held-out self-play partners trained by `ahtbench train-partners self-play` -----------------
# Their specs (with pinned sha256) are data written by the trainer, not code.
SELF_PLAY_INDEX = REPO_ROOT / "partners" / "self-play.json"
if SELF_PLAY_INDEX.is_file():
    for _d in json.loads(SELF_PLAY_INDEX.read_text()):
        register(spec_from_dict(_d))
