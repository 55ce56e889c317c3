"""Benchmarks that print ratios against a baseline measured in the same run (docs/PERFORMANCE.md).

``fastervoxelpose bench SUITE`` (= ``python -m fastervoxelpose.bench SUITE``):

* ``volume``: the Rust volume-core kernels against the torch ``grid_sample`` reference;
* ``e2e``: heatmaps in, poses out, per-module breakdown, fp32 and bf16, Rust and torch geometry;
* ``voxelpose``: the VoxelPose 3D-CNN architecture (untrained) on the same inputs;
* ``scaling``: people 1..10, cameras x space sizes, JLN cube sizes with MACs and parameters;
* ``threads``: torch/OpenMP thread settings with and without a competing busy process;
* ``embed``: dtype conversion, batch and pickling costs of the volume core;
* ``infer``: the ``infer`` path on real keypoint folders, the proposal gate on against off;
* ``refine``: the verification and refinement stage per person, against a per-point loop;
* ``widths``: narrower networks and 32^3 / 64^3 cubes: parameters, MACs, inference and training ms;
* ``train``: training samples/s per core, today's step against the cheaper ones, interleaved;
* ``family``: heatmaps to poses, the CPU-sized family against the reference width and the reference method;
* ``onnx``: the exported networks in onnxruntime against the torch model, ms per frame;
* ``pipeline``: a shipped model frame by frame against the overlapped :class:`Pipeline`;
* ``all --out DIR``: every suite, the tables (markdown + JSON) and the PNG plots.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Sequence

from .common import PEOPLE, STANDING_PANOPTIC15, machine_summary, median_ms, panoptic_rig, scene_heatmaps, scene_poses
from .volume import Row, format_rows, volume_benchmark

__all__ = ["PEOPLE", "STANDING_PANOPTIC15", "panoptic_rig", "scene_poses", "scene_heatmaps", "median_ms",
           "machine_summary", "Row", "volume_benchmark", "format_rows", "SUITES", "add_arguments", "run", "main"]

#: suite -> (module with add_arguments/run, one-line help)
SUITES: dict[str, tuple[str, str]] = {
    "volume": (".volume", "Rust volume-core kernels vs the torch grid_sample reference"),
    "e2e": (".end_to_end", "heatmaps in, poses out: per-module breakdown, fp32/bf16, Rust vs torch geometry"),
    "voxelpose": (".voxelpose_baseline", "the VoxelPose 3D-CNN baseline vs Faster VoxelPose, same inputs"),
    "scaling": (".scaling", "people 1..10, cameras x spaces, JLN cube sizes (MACs, parameters, memory)"),
    "threads": (".threads", "torch/OpenMP thread settings with and without a competing busy process"),
    "embed": (".embed", "embedding costs: float16/bfloat16/float64 frames, batches, pickling a builder"),
    "infer": (".infer", "the infer path on real keypoint folders: proposal gate on vs off vs the network alone"),
    "refine": (".refine", "verification and refinement cost per person, keypoints and heatmaps, vs a per-point loop"),
    "widths": (".widths", "narrower bird's-eye and plane networks, 32^3 vs 64^3: parameters, MACs, inference and training ms"),
    "train": (".train_step", "training samples/s per core: today's step against the cheaper ones (A/B, interleaved)"),
    "family": (".cpu_family", "heatmaps to poses: the CPU-sized model family vs the reference width and method, 1-10 people"),
    "onnx": (".onnx", "the exported networks in onnxruntime vs the torch model, ms per frame on held-out scenes"),
    "pipeline": (".pipeline", "frames/s of a shipped model: frame by frame vs Pipeline.run (overlapped)"),
    "all": (".report", "every suite, tables (markdown + JSON) and PNG plots into --out"),
}


def _module(suite: str):  # type: ignore[no-untyped-def]
    return importlib.import_module(SUITES[suite][0], __name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="suite", required=True, metavar="SUITE")
    for name, (_, help_text) in SUITES.items():
        _module(name).add_arguments(sub.add_parser(name, help=help_text, description=help_text))


def run(args: argparse.Namespace) -> int:
    return int(_module(args.suite).run(args))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fastervoxelpose.bench", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))
