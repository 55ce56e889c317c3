"""Exports of a model's four CNNs for deployment: TorchScript and ONNX (``fastervoxelpose export``)."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ..models import FasterVoxelPose

#: The revision of the exported ONNX graphs: part of the export cache's key, so that a cached
#: export of an older graph (same weights, same package version) is not reused. 2: the weight
#: network as its layers (onnxruntime runs them faster than the phase convolution).
ONNX_GRAPH_REVISION = 2


def torchscript_available() -> bool:
    """Whether this torch still has the TorchScript tracer (torch 2.16 removed ``torch.jit.trace``)."""
    return hasattr(torch.jit, "trace")


def torchscript_unavailable_message() -> str:
    return (f"--torchscript: this torch ({torch.__version__}) has no TorchScript tracer (torch.jit.trace "
            "is gone since torch 2.16); export the networks as ONNX instead: fastervoxelpose export onnx "
            "--model CHECKPOINT --out DIR")


def export_torchscript(model: FasterVoxelPose, out_dir: str | Path) -> list[Path]:
    """Traces ``birds_eye``, ``height``, ``plane_net`` and ``weight_net`` (eval mode) at the
    model's config shapes; writes ``<name>.pt`` and ``config.json``. Returns the paths.

    Raises:
        RuntimeError: this torch has no TorchScript tracer (:func:`torchscript_available`).
    """
    if not torchscript_available():
        raise RuntimeError(torchscript_unavailable_message())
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
    from .onnx import NETWORKS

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
