"""One training run's plumbing, shared by the self-play populations (`train.population`) and
the reference entries (`train.reference`): its PPO config under a budget's recipe, saving its
checkpoint with a manifest (config, seed, steps, wall time, revision, sha256) and learning curve,
and telling whether a checkpoint on disk was trained with a given config.

Long runs survive interruption: resume state lives outside the work tree (under
`native.cache_dir()/train-reference`, see `work_dir`), and so does a copy of every finished
population agent, whose weights the repository does not keep; a rerun of the same command
continues exactly.
"""

from __future__ import annotations

import hashlib
import json
import platform
import subprocess
from pathlib import Path

import torch

from ahtbench import __version__, nets
from ahtbench.native import cache_dir
from ahtbench.partners import REPO_ROOT
from ahtbench.train.entries import LOW_GAMMA_SEEDS, LOW_GAMMAS, Budget
from ahtbench.train.ppo import PPOConfig, config_dict, save_curve


def gamma_of(seed: int) -> float:
    return LOW_GAMMAS[LOW_GAMMA_SEEDS.index(seed)] if seed in LOW_GAMMA_SEEDS else 0.99


def git_revision() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def short_hash(values) -> str:
    return hashlib.sha256(json.dumps(list(values)).encode()).hexdigest()[:12]


def relative_path(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path.resolve())


def save_run(
    path: Path,
    model: nets.ActorCritic,
    layout: str,
    config: PPOConfig,
    seed: int,
    env_steps: int,
    seconds: float,
    curve: list[dict],
    extra: dict,
) -> nets.Manifest:
    manifest = nets.save_policy(
        path,
        model,
        layout=layout,
        seed=seed,
        steps=env_steps,
        trainer="ppo",
        extra={
            "config": config_dict(config),
            "wall_time_s": round(seconds, 1),
            "git_revision": git_revision(),
            "ahtbench_version": __version__,
            "machine": f"{platform.machine()} {torch.get_num_threads()} torch threads",
            **extra,
        },
    )
    save_curve(path.with_suffix(".csv"), curve)
    return manifest


def work_dir(out_dir: Path) -> Path:
    """Resume state of the runs writing into `out_dir`, kept outside the work tree."""
    return cache_dir() / "train-reference" / short_hash([str(Path(out_dir).resolve())])


def checkpoint_resume_file(path: Path) -> Path:
    """Where the run that writes checkpoint `path` keeps its resume state."""
    return work_dir(path.parent) / path.with_suffix(".resume.pt").name


def run_config(layout: str, budget: Budget, steps_of: str, **changes) -> PPOConfig:
    """The PPO config of one run under `budget` on `layout`: its recipe's steps and changes."""
    recipe = budget.recipe(layout)
    fields = {
        "layout": layout,
        "env_steps": getattr(recipe, steps_of),
        "games": budget.games,
        "rollout_steps": budget.rollout_steps,
        **dict(recipe.ppo),
        **changes,
    }
    return PPOConfig(**fields)


def recipe_extra(layout: str, budget: Budget) -> dict:
    return {"budget": budget.name, "recipe_changes": dict(budget.recipe(layout).ppo)}


def copy_checkpoint(source: Path, target: Path) -> None:
    import shutil

    target.parent.mkdir(parents=True, exist_ok=True)
    for suffix in (".json", ".csv", ".pt"):  # the weights last: a checkpoint counts once .pt is
        if suffix == ".csv" and not source.with_suffix(suffix).is_file():
            continue  # a snapshot has no learning curve of its own
        tmp = target.with_suffix(suffix + ".tmp")
        shutil.copyfile(source.with_suffix(suffix), tmp)
        tmp.replace(target.with_suffix(suffix))


def trained_with(path: Path, config: PPOConfig, **extra) -> bool:
    """Whether `path` is a finished checkpoint trained with exactly `config` and these manifest
    `extra` values (a checkpoint of another budget or recipe is retrained, never kept under the
    new one's name)."""
    try:
        manifest = nets.read_manifest(path)
    except (nets.CheckpointError, OSError):
        return False
    recorded = manifest.extra
    return recorded.get("config") == config_dict(config) and all(
        recorded.get(k) == v for k, v in extra.items()
    )


def is_complete(path: Path) -> bool:
    """A checkpoint whose manifest exists and whose weights match its sha256."""
    try:
        nets.read_manifest(path)
    except (nets.CheckpointError, OSError):
        return False
    return True


def bind_progress(progress, task: str, total: int):
    if progress is None:
        return None
    return lambda row: progress(task, total, row)


def read_curve(path: Path) -> list[dict]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))
