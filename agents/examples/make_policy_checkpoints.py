"""Make the bundled example checkpoints: JaxMARL's IPPO-FF MLP behaviour-cloned from the chef.

For each classic layout: play the scripted chef with itself (and, for variety, with a uniformly
random partner), record both seats' observations and the chef's actions, and fit the actor of an
`ahtbench.nets.ActorCritic` by cross-entropy (the critic stays at its initialisation). Writes
``checkpoints/<layout>.pt`` and ``checkpoints/<layout>.json`` beside this file. Deterministic for
a given --seed (torch on CPU); takes about a minute on two cores.

    python agents/examples/make_policy_checkpoints.py [--seed 0] [--out DIR] [--layouts ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ahtbench.agent import RandomAgent
from ahtbench.nets import ActorCritic, PolicyConfig, save_policy
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import HORIZON
from ahtbench.overcooked.layouts import LAYOUTS, get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.scripted import ScriptedChef

GAMES = 32
EPOCHS = 12
BATCH = 512
LR = 1e-3


def chef_demonstrations(layout: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(M, H, W, 26) uint8 observations and (M,) chef actions from chef+chef and chef+random."""
    xs, ys = [], []
    for k, partner in enumerate((ScriptedChef(layout), RandomAgent(layout))):
        chef = ScriptedChef(layout)
        state = engine.reset(get_layout(layout), GAMES, seed + k)
        chef.reset(GAMES, seed + k)
        partner.reset(GAMES, seed + k + 100)
        obs = observe(state)
        for _ in range(HORIZON):
            a0 = chef.act(obs[0])
            a1 = partner.act(obs[1])
            xs.append(obs[0].copy())
            ys.append(a0)
            if k == 0:  # the partner is a chef too: its seat is a demonstration as well
                xs.append(obs[1].copy())
                ys.append(a1)
            state, *_ = engine.step(state, np.stack([a0, a1], axis=1))
            observe(state, out=obs)
    return np.concatenate(xs), np.concatenate(ys).astype(np.int64)


def behaviour_clone(layout: str, seed: int) -> tuple[ActorCritic, dict]:
    x, y = chef_demonstrations(layout, seed)
    torch.manual_seed(seed)
    model = ActorCritic(PolicyConfig.for_layout(layout), seed=seed)
    opt = torch.optim.Adam(model.actor.parameters(), lr=LR)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    g = torch.Generator().manual_seed(seed)
    for _ in range(EPOCHS):
        for idx in torch.randperm(len(xt), generator=g).split(BATCH):
            loss = torch.nn.functional.cross_entropy(model.logits(xt[idx]), yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        accuracy = (model.logits(xt).argmax(1) == yt).float().mean().item()
    return model, {
        "samples": len(x),
        "epochs": EPOCHS,
        "batch": BATCH,
        "lr": LR,
        "train_accuracy": round(accuracy, 4),
        "data": "scripted chef with chef and with random partners",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "checkpoints")
    parser.add_argument("--layouts", nargs="+", default=list(LAYOUTS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    for layout in args.layouts:
        model, info = behaviour_clone(layout, args.seed)
        manifest = save_policy(
            args.out / f"{layout}.pt",
            model,
            layout=layout,
            seed=args.seed,
            steps=info["samples"],
            trainer="bc-chef",
            extra=info,
        )
        print(
            f"{layout}: {info['samples']} samples, train accuracy {info['train_accuracy']:.3f},"
            f" sha256 {manifest.sha256[:12]}"
        )


if __name__ == "__main__":
    main()
