"""``fastervoxelpose export``: a checkpoint as a compact shipped-style model, and/or its four CNNs
as TorchScript or ONNX for deployment without this package's Python code.

    fastervoxelpose export CHECKPOINT --out model.safetensors           # fp16 weights + metadata
    fastervoxelpose export CHECKPOINT --torchscript nets/               # birds_eye.pt, height.pt, plane.pt, weight.pt
    fastervoxelpose export onnx --model NAME --out DIR                  # birds_eye.onnx ... + config.json

The ONNX files run in :class:`fastervoxelpose.runtime.onnx.OnnxModel` (onnxruntime + the Rust
core, no torch), with dynamic batch / proposal axes (and dynamic bird's-eye grid and height
axes, so one export serves any capture space at the model's voxel spacing).

The safetensors output loads with :func:`fastervoxelpose.io.checkpoints.load_checkpoint` (the
weights are converted back to float32). The TorchScript files are the networks alone, traced at
the config's shapes with dynamic batch: the volume back-projection (the Rust core) and the
proposal logic stay in :class:`fastervoxelpose.models.FasterVoxelPose`; a ``config.json`` beside
them records the :class:`ModelConfig` they belong to.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..core.validation import argument_names
from ..runtime.export import export_onnx, export_torchscript, torchscript_available, torchscript_unavailable_message
from ..runtime.loading import load_model


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="checkpoint path or shipped model name; or 'onnx' (with --model and --out DIR; "
                        "a checkpoint file named onnx: ./onnx)")
    parser.add_argument("--model", help="with 'onnx': the checkpoint path or shipped model name to export")
    parser.add_argument("--out", help="write the model as fp16 safetensors (+ .json metadata) to this file; "
                                      "with 'onnx': the output folder")
    parser.add_argument("--fp32", action="store_true", help="keep float32 weights in --out")
    parser.add_argument("--torchscript", metavar="DIR", help="write the four CNNs as TorchScript to this folder "
                                                              "(torch < 2.16, which removed the TorchScript tracer)")


def run(args: argparse.Namespace) -> int:
    if args.checkpoint == "onnx":  # always the ONNX export (a checkpoint file named onnx: pass ./onnx)
        if not args.model or not args.out:
            raise ValueError("export onnx: --model NAME (a shipped model or checkpoint) and --out DIR are needed")
        with argument_names({"spec": "--model"}):
            model, origin = load_model(args.model)
        paths = export_onnx(model, args.out)
        size = sum(p.stat().st_size for p in paths) / 1e6
        print(f"model: {origin}; wrote {', '.join(p.name for p in paths)} to {args.out} ({size:.1f} MB)")
        return 0
    if args.model:
        raise ValueError(f"--model: only used with 'export onnx', got a checkpoint {args.checkpoint!r} as well")
    if not (args.out or args.torchscript):
        raise ValueError("--out / --torchscript: give at least one")
    if args.torchscript and not torchscript_available():  # before anything is written
        raise ValueError(torchscript_unavailable_message())
    with argument_names({"spec": "CHECKPOINT"}):
        model, origin = load_model(args.checkpoint)
    print(f"model: {origin}, skeleton {model.config.skeleton}, {sum(p.numel() for p in model.parameters()):,} parameters")
    if args.out:
        from ..io.checkpoints import save_checkpoint
        from ..runtime.zoo import export_model

        out = Path(args.out)
        src = Path(args.checkpoint)
        if not src.exists():  # a shipped name: write it out first
            src = out.with_suffix(".src.safetensors")
            save_checkpoint(model, src)
        path = export_model(src, out.stem, out_dir=out.parent, half=not args.fp32)
        if src != Path(args.checkpoint):
            src.unlink()
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, {'float32' if args.fp32 else 'float16'})")
    if args.torchscript:
        paths = export_torchscript(model, args.torchscript)
        print(f"wrote {', '.join(p.name for p in paths)} to {args.torchscript}")
    return 0
