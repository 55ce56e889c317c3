"""``fastervoxelpose bench infer``: the ``infer`` path on real keypoint folders (OpenPose JSON in,
refined and tracked poses out), frames held in memory so that the file reading is left out,
with the proposal gate (:mod:`fastervoxelpose.refine.gate`) on against off and against the
network alone, interleaved round by round on the same frames.

The default input is the packaged Pose2Sim sample (4 cameras, real OpenPose BODY_25B, one
participant); ``--keypoints/--rig`` take any folder ``infer`` reads.
"""

from __future__ import annotations

import argparse
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.allocator import keep_freed_memory
from ..core.kernels import set_num_threads as set_core_threads
from ..core.space import Space
from ..io.results import FrameResult
from ..io.sources import openpose_frames
from ..refine import RefineConfig
from ..rigs.formats import load_rig
from ..runtime.loading import load_model, rig_geometry
from ..runtime.pipeline import run_inference
from .common import check_run_arguments, machine_summary

__all__ = ["infer_benchmark"]

_DEMO = Path(str(resources.files("fastervoxelpose").joinpath("data", "demo", "pose2sim")))

#: (row name, refine mode, proposal gate in mm or 0 for off)
VARIANTS = (("network alone (--refine none)", "none", 0.0),
            ("refined, no proposal gate (before)", "full", 0.0),
            ("refined, proposal gate (default)", "full", RefineConfig().gate_mm))


def infer_benchmark(keypoints: str | Path = _DEMO / "pose", rig_path: str | Path = _DEMO / "Calib_qualisys.toml",
                    skeleton: str = "body25b", model_name: str = "universal",
                    space_center: tuple[float, float, float] = (-900.0, 0.0, 800.0),
                    space_size: tuple[float, float, float] = (6000.0, 6000.0, 2000.0),
                    rounds: int = 3, max_frames: int | None = None) -> list[dict[str, Any]]:
    """Per variant of :data:`VARIANTS`: the median over ``rounds`` of the ms per frame (model,
    and the rest: refinement and tracking; files not counted), frames/s, and the proposals the joint network ran on
    and the people out, per frame."""
    rig = load_rig(rig_path)
    model, _ = load_model(model_name)
    geometry = rig_geometry(model, rig)
    model.adapt(Space(tuple(space_size), tuple(space_center), model.config.space.voxels), geometry, regrid=True)
    _, frames_it = openpose_frames(keypoints, rig, model, skeleton, geometry=geometry, limit=max_frames)
    frames = list(frames_it)
    run_inference(model, rig, frames[:1], refine="none")  # warm: the sampling tables are built once per model
    timings: dict[str, list[dict[str, float]]] = {name: [] for name, _, _ in VARIANTS}
    for _ in range(rounds):
        for name, refine, gate_mm in VARIANTS:
            results: list[FrameResult] = []
            stats = run_inference(model, rig, frames, lambda r, _: results.append(r), refine=refine,
                                  refine_config=RefineConfig(gate_mm=gate_mm))
            n = max(stats.frames, 1)
            timings[name].append({
                "model_ms": 1e3 * stats.model_s / n,
                "rest_ms": 1e3 * stats.refine_s / n,
                "total_ms": 1e3 * (stats.total_s - stats.input_s) / n,
                "proposals": float(np.mean([int(r.output.valid[0].sum()) for r in results])),
                "people": stats.people / n})
    return [{"variant": name, "frames": len(frames),
             **{k: float(np.median([t[k] for t in timings[name]])) for k in timings[name][0]}}
            for name, _, _ in VARIANTS]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--keypoints", default=str(_DEMO / "pose"),
                        help="OpenPose JSON folders, one per camera (default: the packaged Pose2Sim sample)")
    parser.add_argument("--rig", default=str(_DEMO / "Calib_qualisys.toml"), help="the rig file")
    parser.add_argument("--skeleton", default="body25b", help="the keypoints' skeleton")
    parser.add_argument("--model", default="universal", help="shipped model name or checkpoint")
    parser.add_argument("--space-center", type=float, nargs=3, default=[-900.0, 0.0, 800.0], metavar=("X", "Y", "Z"))
    parser.add_argument("--space-size", type=float, nargs=3, default=[6000.0, 6000.0, 2000.0], metavar=("X", "Y", "Z"))
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (the median is reported)")
    parser.add_argument("--max-frames", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the Rust core follows)")


def run(args: argparse.Namespace) -> int:
    check_run_arguments(args.rounds)
    keep_freed_memory()  # as the infer command does
    torch.set_num_threads(args.threads)
    set_core_threads(args.threads)
    start = time.perf_counter()
    rows = infer_benchmark(args.keypoints, args.rig, args.skeleton, args.model, tuple(args.space_center),
                           tuple(args.space_size), args.rounds, args.max_frames)
    print(f"infer on {args.keypoints} ({rows[0]['frames']} frames held in memory, model {args.model}, "
          f"tracking on), median of {args.rounds} interleaved rounds, {time.perf_counter() - start:.0f} s. "
          f"Machine: {machine_summary()}")
    head = (f"{'variant':<36}  {'model ms':>8}  {'rest ms':>7}  {'frames/s':>8}  {'JLN proposals':>13}  "
            f"{'people':>6}  {'vs before':>9}")
    print(head)
    print("-" * len(head))
    before = rows[1]["total_ms"]
    for r in rows:
        print(f"{r['variant']:<36}  {r['model_ms']:8.1f}  {r['rest_ms']:7.1f}  {1e3 / r['total_ms']:8.2f}  "
              f"{r['proposals']:13.2f}  {r['people']:6.2f}  {before / r['total_ms']:8.2f}x")
    return 0
