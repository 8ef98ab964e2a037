"""`ahtbench export onnx NAME.pt`: an ahtbench checkpoint for other stacks to run."""

from __future__ import annotations

import argparse

from rich.console import Console


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="write an ahtbench checkpoint in a format other stacks run",
        description="Write an ahtbench policy checkpoint in a format other stacks run.",
    )
    sub = p.add_subparsers(dest="export_format", metavar="FORMAT", required=True)
    ox = sub.add_parser(
        "onnx",
        help="the checkpoint's actor as an ONNX model (the onnx extra)",
        description="Write the actor of checkpoint NAME.pt (verified against its manifest) as an "
        "ONNX model: input 'obs' (B, H, W, 26) uint8, output 'logits' (B, 6) float32, metadata "
        "ahtbench_layout and deterministic. `ahtbench evaluate NAME.onnx` gives the numbers "
        "NAME.pt gives. Needs the onnx extra.",
    )
    ox.add_argument("checkpoint", metavar="NAME.pt", help="the checkpoint to export")
    ox.add_argument("--out", required=True, metavar="NAME.onnx", help="the ONNX file to write")
    ox.add_argument(
        "--deterministic",
        action="store_true",
        help="mark the model deterministic: players take the argmax of its logits instead of "
        "sampling from them (NAME.pt samples)",
    )
    ox.set_defaults(run=run_onnx)


def run_onnx(args: argparse.Namespace) -> int:
    from ahtbench.interop.onnx_export import export_onnx
    from ahtbench.nets import CheckpointError

    try:
        out = export_onnx(args.checkpoint, args.out, deterministic=args.deterministic)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {args.checkpoint} does not exist") from None
    Console().print(
        f"wrote {out}; evaluate it with: ahtbench evaluate {out}", highlight=False, soft_wrap=True
    )
    return 0
