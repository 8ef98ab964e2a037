"""`ahtbench import jaxmarl PARAMS`: an agent trained in another stack becomes a checkpoint."""

from __future__ import annotations

import argparse

from rich.console import Console

# ahtbench.nets.ACTIVATIONS' keys, named here so that building the parser needs no torch
# (tests/test_cli.py checks both)
ACTIVATION_NAMES = ("relu", "tanh")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "import",
        help="convert an agent trained in another stack into an ahtbench checkpoint",
        description="Convert an agent trained elsewhere into an ahtbench policy checkpoint "
        "(NAME.pt + NAME.json, format ahtbench-policy-v1), which evaluate, play and serve take "
        "like any checkpoint. ONNX models need no import: pass the .onnx itself.",
    )
    sub = p.add_subparsers(dest="import_format", metavar="FORMAT", required=True)
    jm = sub.add_parser(
        "jaxmarl",
        help="JaxMARL IPPO-FF ActorCritic params (flax msgpack, .npz or pickle)",
        description="Convert the params of JaxMARL's IPPO-FF ActorCritic (baselines/IPPO/"
        "ippo_ff_overcooked.py), as saved by flax.serialization.to_bytes, or as a .npz or pickle "
        "of the same tree (Dense_0 ... with kernel and bias), into an ahtbench checkpoint. The "
        "layer widths are read from the params; the actor is kept and the critic dropped. Needs "
        "no jax or flax; flax's msgpack needs the jaxmarl extra (msgpack).",
    )
    jm.add_argument("params", metavar="PARAMS", help="the params file")
    jm.add_argument(
        "--layout",
        required=True,
        metavar="LAYOUT",
        help="the layout it was trained on: ahtbench's name or JaxMARL's (asymm_advantages, "
        "coord_ring, forced_coord)",
    )
    jm.add_argument("--out", required=True, metavar="NAME.pt", help="the checkpoint to write")
    jm.add_argument(
        "--activation",
        choices=ACTIVATION_NAMES,
        default=None,
        help="the network's activation, which the weights do not show; default: the one the "
        "file records (a top-level 'activation' or config['ACTIVATION']), else tanh, "
        "JaxMARL's default",
    )
    jm.set_defaults(run=run_jaxmarl)


def run_jaxmarl(args: argparse.Namespace) -> int:
    from ahtbench.interop.jaxmarl import import_params

    manifest = import_params(args.params, args.layout, args.out, args.activation)
    config = manifest.config
    Console().print(
        f"wrote {args.out} ({manifest.layout}, actor {config.obs_dim}-"
        f"{'-'.join(map(str, config.hidden))}-{config.n_actions} {config.activation}, "
        f"sha256 {manifest.sha256[:12]}); evaluate it with: ahtbench evaluate {args.out}",
        highlight=False,
        soft_wrap=True,
    )
    return 0
