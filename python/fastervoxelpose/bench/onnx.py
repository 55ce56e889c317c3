"""``fastervoxelpose bench onnx``: the ONNX runtime path against the torch model on the same frames."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..core.cameras import CameraRig
from ..io.checkpoints import read_checkpoint_metadata
from ..rigs.formats import load_rig
from ..runtime.export import export_onnx
from ..runtime.loading import load_model
from ..runtime.onnx import OnnxModel
from ..training.config import config_from_dict
from ..training.data import SceneDataset, load_pose_sources


def benchmark(folder: str | Path, torch_model: Any, heatmaps: np.ndarray, rig: CameraRig, repeats: int = 5,
              threads: int = 1) -> dict[str, float]:
    """Median ms per call of ``torch_model`` (a :class:`FasterVoxelPose`, run under
    ``torch.no_grad``) and of :class:`OnnxModel` on the same heatmaps, interleaved in one run,
    both on ``threads`` CPU threads, after one warm-up call each (which builds the sampling
    tables). Returns ``{"torch_ms", "onnx_ms", "speedup", "max_pose_diff_mm"}``."""
    import torch

    torch.set_num_threads(threads)
    onnx_model = OnnxModel(folder, threads=threads)
    onnx_model.config = torch_model.config
    x = torch.from_numpy(np.ascontiguousarray(heatmaps, dtype=np.float32))
    t_times, o_times = [], []
    with torch.no_grad():
        ref = torch_model(x, rig)
        got = onnx_model(heatmaps, rig)
        for _ in range(repeats):
            t0 = time.perf_counter()
            torch_model(x, rig)
            t1 = time.perf_counter()
            onnx_model(heatmaps, rig)
            t2 = time.perf_counter()
            t_times.append(t1 - t0)
            o_times.append(t2 - t1)
    per_frame = 1000.0 / heatmaps.shape[0]
    t_ms, o_ms = float(np.median(t_times)) * per_frame, float(np.median(o_times)) * per_frame
    both = ref.valid.numpy() & got.valid
    diff = float(np.abs(ref.poses.numpy()[both] - got.poses[both]).max()) if both.any() else 0.0
    return {"torch_ms": t_ms, "onnx_ms": o_ms, "speedup": t_ms / o_ms, "max_pose_diff_mm": diff,
            "same_valid": float(bool(np.array_equal(ref.valid.numpy(), got.valid)))}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", default="shelf", help="shipped model name or checkpoint (default: shelf)")
    parser.add_argument("--frames", type=int, default=8, help="held-out scenes (seed 2000003), one per call")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per frame and backend (median)")
    parser.add_argument("--threads", type=int, default=1, help="CPU threads of both backends")


def run(args: argparse.Namespace) -> int:
    model, origin = load_model(args.model)
    meta = read_checkpoint_metadata(getattr(model, "zoo_path", args.model))
    tcfg = config_from_dict(meta["extra"]["training_config"], f"{args.model} (embedded config)")
    rig = load_rig(tcfg.data.rig, tcfg.data.rig_names)
    sources = load_pose_sources(tcfg.data, model.config.skeleton)
    scenes = SceneDataset(sources.holdout or sources.train, rig, model.config, tcfg.data, 2_000_003, args.frames)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        export_onnx(model, tmp)
        for i in range(args.frames):
            item = scenes[i]
            r = benchmark(tmp, model, item["heatmaps"][None], rig, repeats=args.repeats, threads=args.threads)
            rows.append((int(item["num_people"]), r))
            print(f"frame {i}: {item['num_people']} people  torch {r['torch_ms']:.1f} ms  onnxruntime "
                  f"{r['onnx_ms']:.1f} ms  ({r['speedup']:.2f}x)  max |pose diff| {r['max_pose_diff_mm']:.2e} mm")
    t = float(np.mean([r["torch_ms"] for _, r in rows]))
    o = float(np.mean([r["onnx_ms"] for _, r in rows]))
    print(f"{origin}, {args.threads} thread(s), {args.frames} frames: torch {t:.1f} ms/frame, onnxruntime {o:.1f} "
          f"ms/frame, ratio {t / o:.2f}x")
    return 0
