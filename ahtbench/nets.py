"""Torch policies on the flattened observation and their checkpoint format (`.pt` + JSON manifest).

The default network is JaxMARL's IPPO-FF actor-critic: separate actor and critic MLPs, two hidden
layers of 64 tanh units each, orthogonal initialisation (gain sqrt(2) for hidden layers, 0.01 for
the actor's output, 1 for the critic's), on the observation flattened row-major to H * W * 26
float32 inputs.

A checkpoint is two files side by side:

* ``NAME.pt``: ``torch.save({"state_dict": ...})``, tensors only, so it loads with
  ``torch.load(weights_only=True)`` and cannot run code;
* ``NAME.json``: the manifest (`Manifest`): format tag, network config, the layout it was made for,
  seed, training steps, trainer, and the sha256 of ``NAME.pt``, which `load_policy` verifies.

Trainers write checkpoints with `save_policy`; `ahtbench evaluate NAME.pt` plays them with
`PolicyAgent`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ahtbench import __version__
from ahtbench.errors import UserError
from ahtbench.hashing import sha256_file
from ahtbench.overcooked.engine import N_ACTIONS
from ahtbench.overcooked.layouts import get_layout
from ahtbench.overcooked.observe import observation_shape

CHECKPOINT_FORMAT = "ahtbench-policy-v1"
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


class CheckpointError(UserError):
    """A checkpoint or manifest that cannot be loaded as it is."""


@dataclass(frozen=True)
class PolicyConfig:
    """The shape of an `ActorCritic`; stored in the manifest so a checkpoint rebuilds itself.

    Attributes:
        obs_shape: (H, W, 26) of the layout the policy plays.
        hidden: widths of the hidden layers of the actor and of the critic.
        activation: "tanh" (JaxMARL's default) or "relu".
        n_actions: size of the action space (6).
    """

    obs_shape: tuple[int, int, int]
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    n_actions: int = N_ACTIONS

    def __post_init__(self) -> None:
        object.__setattr__(self, "obs_shape", tuple(int(d) for d in self.obs_shape))
        object.__setattr__(self, "hidden", tuple(int(d) for d in self.hidden))
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {sorted(ACTIVATIONS)}; got {self.activation!r}"
            )

    @classmethod
    def for_layout(cls, layout: str, **kwargs) -> PolicyConfig:
        return cls(obs_shape=observation_shape(get_layout(layout)), **kwargs)

    @property
    def obs_dim(self) -> int:
        return math.prod(self.obs_shape)


def _mlp(
    sizes: list[int], activation: type[nn.Module], out_gain: float, generator: torch.Generator
) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        linear = nn.Linear(n_in, n_out)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, out_gain if last else math.sqrt(2), generator=generator)
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(activation())
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """JaxMARL IPPO-FF: actor logits and critic value from the flattened observation.

    Args:
        config: layer sizes and activation.
        seed: seeds the orthogonal initialisation (the same seed gives the same weights).
    """

    def __init__(self, config: PolicyConfig, seed: int = 0) -> None:
        super().__init__()
        self.config = config
        g = torch.Generator().manual_seed(seed)
        act = ACTIVATIONS[config.activation]
        sizes = [config.obs_dim, *config.hidden]
        self.actor = _mlp([*sizes, config.n_actions], act, 0.01, g)
        self.critic = _mlp([*sizes, 1], act, 1.0, g)

    def flatten(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        """(B, H, W, 26) uint8 -> (B, H * W * 26) float32."""
        x = torch.as_tensor(obs)
        return x.reshape(x.shape[0], -1).float()

    def forward(self, obs: np.ndarray | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, H, W, 26) observations -> ((B, 6) float32 logits, (B,) float32 values)."""
        x = self.flatten(obs)
        return self.actor(x), self.critic(x).squeeze(-1)

    def logits(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        """(B, H, W, 26) observations -> (B, 6) float32 logits (the actor alone)."""
        return self.actor(self.flatten(obs))


@dataclass(frozen=True)
class Manifest:
    """What a checkpoint is: everything but the weights. Stored as NAME.json beside NAME.pt.

    Attributes:
        config: the network's shape.
        layout: the layout the policy was trained for (its input size depends on it).
        seed: the training seed.
        steps: environment steps of training (0 for an untrained network).
        trainer: what made it, e.g. "ppo", "bc", "init".
        sha256: hex digest of the NAME.pt file.
        created: ISO 8601 UTC time of saving.
        ahtbench_version: version that saved it.
        extra: free-form trainer details (hyperparameters, data sources).
        format: `CHECKPOINT_FORMAT`.
    """

    config: PolicyConfig
    layout: str
    seed: int
    steps: int
    trainer: str
    sha256: str
    created: str
    ahtbench_version: str = __version__
    extra: dict = field(default_factory=dict)
    format: str = CHECKPOINT_FORMAT

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True) + "\n"


def manifest_path(checkpoint: str | Path) -> Path:
    return Path(checkpoint).with_suffix(".json")


def save_policy(
    path: str | Path,
    model: ActorCritic,
    *,
    layout: str,
    seed: int,
    steps: int,
    trainer: str,
    extra: dict | None = None,
) -> Manifest:
    """Write NAME.pt and its manifest NAME.json; returns the manifest.

    Args:
        path: the .pt file to write (its folder is created).
        model: the network; its config goes into the manifest.
        layout: the layout the network plays; its observation shape must match the config.
        seed, steps, trainer, extra: provenance recorded in the manifest.
    """
    path = Path(path)
    if path.suffix != ".pt":
        raise ValueError(f"checkpoint path must end in .pt; got {path}")
    layout_name = get_layout(layout).name
    if observation_shape(get_layout(layout)) != model.config.obs_shape:
        raise ValueError(f"model input {model.config.obs_shape} does not fit layout {layout_name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict()}, path)
    manifest = Manifest(
        config=model.config,
        layout=layout_name,
        seed=int(seed),
        steps=int(steps),
        trainer=trainer,
        sha256=sha256_file(path),
        created=datetime.now(UTC).replace(microsecond=0).isoformat(),
        extra=dict(extra or {}),
    )
    manifest_path(path).write_text(manifest.to_json())
    return manifest


def read_manifest(path: str | Path) -> Manifest:
    """Parse and check the manifest of checkpoint `path` (NAME.pt) without loading the weights.

    Raises:
        CheckpointError: missing or unreadable manifest, wrong format, or a sha256 that does not
            match NAME.pt.
    """
    path = Path(path)
    mpath = manifest_path(path)
    where = f"checkpoint {path}"
    if not path.is_file() and not mpath.is_file():
        raise CheckpointError(f"{where} does not exist")
    if not mpath.is_file():
        raise CheckpointError(
            f"{where} has no manifest {mpath.name} beside it; checkpoints are "
            "written with ahtbench.nets.save_policy"
        )
    try:
        raw = json.loads(mpath.read_text())
        if raw.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(
                f"{where}: manifest {mpath.name} has format "
                f"{raw.get('format')!r}; expected {CHECKPOINT_FORMAT!r}"
            )
        raw["config"] = PolicyConfig(**raw["config"])
        manifest = Manifest(**raw)
    except CheckpointError:
        raise
    except (ValueError, TypeError, KeyError, AttributeError) as err:
        raise CheckpointError(
            f"{where}: manifest {mpath.name} is malformed ({type(err).__name__}: {err})"
        ) from None
    actual = sha256_file(path)
    if actual != manifest.sha256:
        raise CheckpointError(
            f"{where}: sha256 {actual[:12]}... does not match the manifest's "
            f"{str(manifest.sha256)[:12]}...; the file changed after it was saved"
        )
    try:
        expected_shape = observation_shape(get_layout(manifest.layout))
    except UserError:
        raise CheckpointError(
            f"{where}: manifest names an unknown layout {manifest.layout!r}"
        ) from None
    if expected_shape != manifest.config.obs_shape:
        raise CheckpointError(
            f"{where}: config obs_shape {manifest.config.obs_shape} does not fit "
            f"layout {manifest.layout} {expected_shape}"
        )
    return manifest


def load_policy(path: str | Path) -> tuple[ActorCritic, Manifest]:
    """Load a checkpoint written by `save_policy`, verifying its manifest and sha256.

    Raises:
        CheckpointError: see `read_manifest`; also weights that do not fit the config.
    """
    manifest = read_manifest(path)
    model = ActorCritic(manifest.config)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        model.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError, TypeError, EOFError, OSError) as err:
        msg = str(err).splitlines()[0] if str(err) else ""
        raise CheckpointError(
            f"checkpoint {path}: weights do not load into the manifest's network "
            f"({type(err).__name__}: {msg})"
        ) from None
    model.eval()
    return model, manifest


class PolicyAgent:
    """Plays an `ActorCritic`'s actor: samples from its softmax (or takes the argmax if greedy).

    Sampling uses a numpy Generator seeded by `reset`, so a run is reproducible.

    Args:
        model: the network.
        greedy: take the most likely action instead of sampling.
        frozen: the weights never change again (a checkpoint's): the actor then runs from a
            copy of them in C (`ahtbench.mlp_kernel`), which computes torch's logits bit for bit.
    """

    def __init__(self, model: ActorCritic, greedy: bool = False, frozen: bool = False) -> None:
        self.model = model.eval()
        self.greedy = greedy
        self._rng = np.random.default_rng(0)
        self._actor = None
        if frozen:
            from ahtbench.mlp_kernel import FrozenMLP

            self._actor = FrozenMLP(self.model.actor, codes=True)

    @classmethod
    def from_checkpoint(cls, path: str | Path, greedy: bool = False) -> PolicyAgent:
        return cls(load_policy(path)[0], greedy=greedy, frozen=True)

    def reset(self, n_games: int, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """(B, H, W, 26) uint8 observations -> (B, 6) float32 logits of the actor."""
        if self._actor is not None:
            return self._actor(obs)
        with torch.inference_mode():
            return self.model.logits(obs).numpy()

    def act(self, obs: np.ndarray) -> np.ndarray:
        logits = self.logits(obs)
        return logits.argmax(axis=1) if self.greedy else sample_actions(logits, self._rng)


def sample_actions(logits: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(B, A) logits -> (B,) int64 actions drawn from their softmax, one uniform draw per game.

    Shared by every player of logits (torch checkpoints, ONNX models), so that the same logits
    and the same seed give the same actions whichever runtime computed them. The arithmetic is
    `ahtbench.mlp_kernel.sample_softmax_numpy`'s (float64 probabilities, running sums), in C
    where that gives the same bits.
    """
    from ahtbench import mlp_kernel

    logits = np.asarray(logits)
    return mlp_kernel.sample_softmax(logits, rng.random(len(logits)))
