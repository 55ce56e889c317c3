"""``fastervoxelpose export``: a checkpoint as a compact shipped-style model, and/or its four CNNs
as TorchScript or ONNX for deployment without this package's Python code.

    fastervoxelpose export CHECKPOINT --out model.safetensors           # fp16 weights + metadata
    fastervoxelpose export CHECKPOINT --torchscript nets/               # birds_eye.pt, height.pt, plane.pt, weight.pt
    fastervoxelpose export onnx --model NAME --out DIR                  # birds_eye.onnx ... + config.json

The ONNX files run in :class:`fastervoxelpose.onnx_backend.OnnxModel` (onnxruntime + the Rust
core, no torch), with dynamic batch / proposal axes (and dynamic bird's-eye grid and height
axes, so one export serves any capture space at the model's voxel spacing).

The safetensors output loads with :func:`fastervoxelpose.checkpoints.load_checkpoint` (the
weights are converted back to float32). The TorchScript files are the networks alone, traced at
the config's shapes with dynamic batch: the volume back-projection (the Rust core) and the
proposal logic stay in :class:`fastervoxelpose.models.FasterVoxelPose`; a ``config.json`` beside
them records the :class:`ModelConfig` they belong to.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from .inference import load_model
from .models import FasterVoxelPose


def export_torchscript(model: FasterVoxelPose, out_dir: str | Path) -> list[Path]:
    """Traces ``birds_eye``, ``height``, ``plane_net`` and ``weight_net`` (eval mode) at the
    model's config shapes; writes ``<name>.pt`` and ``config.json``. Returns the paths."""
    cfg = model.config
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    J, C, (X, Y, Z), N = cfg.num_joints, cfg.detector_channels, cfg.space.voxels, cfg.cube_voxels
    examples = {"birds_eye": (model.birds_eye, torch.rand(1, C, X, Y)),
                "height": (model.height, torch.rand(2, J, Z)),
                "plane": (model.plane_net, torch.rand(3, J, N, N)),
                "weight": (model.weight_net, torch.rand(3, J, N, N))}
    paths = []
    model.eval()
    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit.trace's deprecation and shape-constant notes
        for name, (net, x) in examples.items():
            traced = torch.jit.trace(net, x, check_trace=False, strict=False)
            path = out / f"{name}.pt"
            traced.save(str(path))
            paths.append(path)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    paths.append(out / "config.json")
    return paths


def export_onnx(model: FasterVoxelPose, out_dir: str | Path, opset: int = 17) -> list[Path]:
    """Exports ``birds_eye``, ``height``, ``plane_net`` and ``weight_net`` (eval mode, float32) as
    ``<name>.onnx`` with dynamic axes: the batch and the bird's-eye grid (X, Y) of ``birds_eye``,
    proposals and height bins (Z) of ``height``, proposals x planes of ``plane`` and ``weight``
    (the cube size N stays the config's). Writes ``config.json`` beside them. Returns the paths."""
    from .onnx_backend import NETWORKS

    cfg = model.config
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    J, C, (X, Y, Z), N = cfg.num_joints, cfg.detector_channels, cfg.space.voxels, cfg.cube_voxels
    specs = {"birds_eye": (model.birds_eye, torch.rand(2, C, X, Y),
                           {"bev": {0: "batch", 2: "x", 3: "y"}, "heatmap": {0: "batch", 1: "x", 2: "y"},
                            "size": {0: "batch", 2: "x", 3: "y"}, "offset": {0: "batch", 2: "x", 3: "y"}}),
             "height": (model.height, torch.rand(3, J, Z), {"columns": {0: "proposals", 2: "z"},
                                                            "height": {0: "proposals", 1: "z"}}),
             "plane": (model.plane_net, torch.rand(3, J, N, N), {"planes": {0: "planes"}, "maps": {0: "planes"}}),
             "weight": (model.weight_net, torch.rand(3, J, N, N), {"maps": {0: "planes"}, "weights": {0: "planes"}})}
    if model.birds_eye.offset_head is None:
        raise ValueError("model: ONNX export needs the offset head (offset_head=True); this model has none")
    paths = []
    model.eval()
    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's tracer notes on shape-dependent branches
        for name, (net, x, axes) in specs.items():
            inputs, outputs = NETWORKS[name]
            path = out / f"{name}.onnx"
            torch.onnx.export(net, (x,), str(path), dynamo=False, input_names=list(inputs),
                              output_names=list(outputs), dynamic_axes=axes, opset_version=opset)
            paths.append(path)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    paths.append(out / "config.json")
    return paths


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="checkpoint path or shipped model name; or 'onnx' (with --model and --out DIR; "
                        "a checkpoint file named onnx: ./onnx)")
    parser.add_argument("--model", help="with 'onnx': the checkpoint path or shipped model name to export")
    parser.add_argument("--out", help="write the model as fp16 safetensors (+ .json metadata) to this file; "
                                      "with 'onnx': the output folder")
    parser.add_argument("--fp32", action="store_true", help="keep float32 weights in --out")
    parser.add_argument("--torchscript", metavar="DIR", help="write the four CNNs as TorchScript to this folder")


def run(args: argparse.Namespace) -> int:
    if args.checkpoint == "onnx":  # always the ONNX export (a checkpoint file named onnx: pass ./onnx)
        if not args.model or not args.out:
            raise ValueError("export onnx: --model NAME (a shipped model or checkpoint) and --out DIR are needed")
        model, origin = load_model(args.model)
        paths = export_onnx(model, args.out)
        size = sum(p.stat().st_size for p in paths) / 1e6
        print(f"model: {origin}; wrote {', '.join(p.name for p in paths)} to {args.out} ({size:.1f} MB)")
        return 0
    if args.model:
        raise ValueError(f"--model: only used with 'export onnx', got a checkpoint {args.checkpoint!r} as well")
    if not (args.out or args.torchscript):
        raise ValueError("--out / --torchscript: give at least one")
    model, origin = load_model(args.checkpoint)
    print(f"model: {origin}, skeleton {model.config.skeleton}, {sum(p.numel() for p in model.parameters()):,} parameters")
    if args.out:
        from .checkpoints import save_checkpoint
        from .zoo import export_model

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
