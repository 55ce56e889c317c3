"""``fastervoxelpose bench family``: heatmaps in, poses out (batch 1, the 2D backbone excluded)
for the CPU-sized model family against the reference-width model and a stand-in for the
official implementation, all in one run, interleaved frame by frame, on ``--threads`` cores.

Runners, on the same rendered heatmaps of 1-10 standing COCO-17 people on the Shelf rig (the
``universal`` family's validation rig):

* **reference method** (the stand-in for the official Faster VoxelPose): the reference-width
  networks at the paper's 64^3 cubes, fp32, with ``grid_sample`` geometry (what the official
  code does: per-view bilinear sampling in torch, no sampling table); the official code itself is
  not available here. The joint network runs on as many proposals as there are people.
* **reference width**: the shipped ``universal`` model (32^3), on the backend that
  :func:`~fastervoxelpose.runtime.backend.choose_backend` picks for this CPU (the ``infer``
  default).
* **CPU family**: ``--model`` (all networks at half width), on the same backend;
* **CPU family, torch fp32** (the slow, obvious path of the same weights): its poses are the ones
  the fast path must reproduce within 1 mm.
* **CPU family, default output**: what a user of ``Pipeline`` (and ``infer``) gets from the same
  heatmaps on the chosen backend: the proposal gate before the joint network, then the
  verification and refinement (``refine="full"``, :mod:`fastervoxelpose.refine`), tracking off.
  The runners above are the network alone, which runs the joint network on every proposal,
  ghosts included; the reference method runs it on exactly the true people.
* **CPU family, default output, frame workers** (with ``--threads`` >= 2): the same output from
  one worker process of one thread per core with frames in flight
  (:mod:`fastervoxelpose.runtime.frame_workers`, what ``infer`` runs on long runs): its ms is the
  run's time per frame over ``--repeats`` frames per worker (1 / frames/s, throughput, after the
  workers have started and run their first frames), not one frame's latency, so it is timed after
  the interleaved runners, alone.

Each runner's people are also scored against the scene's true poses (mean joint error of each
true person's nearest output, MPJPE over the people found within 500 mm).

The chosen backend and why, the CPU and the threads are printed with the table. Growth is the
10-people time over the 1-person time of the same runner.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np
import torch

from ..core.allocator import keep_freed_memory
from ..core.cameras import CameraRig
from ..core.heatmap_render import render_heatmaps
from ..core.kernels import num_threads
from ..io.sources import FrameInput
from ..models import FasterVoxelPose
from ..rigs.formats import load_rig
from ..runtime.backend import BackendChoice, cached_onnx_export, choose_backend
from ..runtime.loading import load_model
from ..runtime.frame_workers import run_in_workers
from ..runtime.onnx import OnnxModel
from ..runtime.pipeline import Pipeline
from .common import check_run_arguments, machine_summary, nearest_poses, standing_people, write_json
from .end_to_end import FrameRunner

__all__ = ["family_benchmark", "format_family"]

@dataclass
class _Runner:
    name: str
    call: Callable[[np.ndarray], np.ndarray]  # (V, H, W, J) heatmaps -> (P, J, 3) poses


def _frame_runner(name: str, model: FasterVoxelPose, rig: CameraRig, people: int | None, **kw: Any) -> _Runner:
    runner = FrameRunner(model, rig, people=people, **kw)

    def call(heatmaps: np.ndarray) -> np.ndarray:
        return runner.run(runner.prepare(heatmaps)).poses
    return _Runner(name, call)


def _backend_runner(name: str, model: FasterVoxelPose, rig: CameraRig, choice: BackendChoice,
                    threads: int) -> _Runner:
    """``model`` on the backend ``choice`` names, as ``infer`` runs it."""
    if choice.backend == "onnx":
        onnx_model = _on_backend(model, choice, threads)

        def call(heatmaps: np.ndarray) -> np.ndarray:
            out = onnx_model(heatmaps[None], rig)
            return np.asarray(out.poses[0][out.valid[0]])
        return _Runner(name, call)
    return _frame_runner(name, model, rig, None, bf16=choice.bf16)


def _on_backend(model: FasterVoxelPose, choice: BackendChoice, threads: int) -> FasterVoxelPose | OnnxModel:
    """``model`` on the backend ``choice`` names."""
    if choice.backend == "onnx":
        folder, _ = cached_onnx_export(model)
        runnable = OnnxModel(folder, threads=threads)
        runnable.config = model.config
        return runnable
    return copy.deepcopy(model).optimize_for_inference(bf16=True) if choice.bf16 else model


def _pipeline_runner(name: str, model: FasterVoxelPose, rig: CameraRig, choice: BackendChoice,
                     threads: int) -> _Runner:
    """``model`` on the backend ``choice`` names, through :class:`Pipeline` with its default
    refinement (the proposal gate, verification and refinement), tracking off."""
    pipeline = Pipeline(_on_backend(model, choice, threads), rig, track=False, overlap=False, warm_up=False)

    def call(heatmaps: np.ndarray) -> np.ndarray:
        people = pipeline.process(heatmaps).people
        j = model.config.num_joints
        return np.stack([p.joints for p in people]) if people else np.zeros((0, j, 3), np.float32)
    return _Runner(name, call)


def _worker_throughput(model: FasterVoxelPose, rig: CameraRig, choice: BackendChoice, heatmaps: np.ndarray,
                       workers: int, repeats: int) -> tuple[float, np.ndarray]:
    """ms per frame (throughput) of the default output in ``workers`` frame workers over
    ``repeats`` frames per worker, timed from the result of the warm-up frames (2 per worker: the
    workers' start, tables and sessions) to the last; and the last frame's poses."""
    warm, frames = 2 * workers, 2 * workers + repeats * workers
    marks: list[float] = []
    last: list[np.ndarray] = []

    def on_result(result: Any, frame: Any) -> None:
        marks.append(time.perf_counter())
        j = model.config.num_joints
        last[:] = [np.stack([p.joints for p in result.people]) if result.people else np.zeros((0, j, 3))]

    run_in_workers(_on_backend(model, choice, 1), rig, (FrameInput(i, heatmaps) for i in range(frames)), workers,
                   on_result)
    return 1e3 * (marks[-1] - marks[warm - 1]) / (frames - warm), last[0]


def _truth_error_mm(found: np.ndarray, truth: np.ndarray, limit_mm: float = 500.0) -> tuple[float, int]:
    """MPJPE of each true person's nearest found pose, over those within ``limit_mm``, and how
    many true people were found that way (NaN, 0 when none)."""
    if len(found) == 0:
        return float("nan"), 0
    errors, _ = nearest_poses(truth, found)
    hit = errors <= limit_mm
    return (float(errors[hit].mean()) if hit.any() else float("nan")), int(hit.sum())


def _nearest_difference_mm(a: np.ndarray, b: np.ndarray) -> float:
    """Largest joint distance between each pose of ``a`` and the pose of ``b`` nearest to it (by
    mean joint distance); inf when one side has people and the other none."""
    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else float("inf")
    _, nearest = nearest_poses(a, b)
    return float(np.linalg.norm(a - b[nearest], axis=-1).max())


def family_benchmark(model: str = "universal_cpu", reference: str = "universal", people: tuple[int, ...] = (1, 4, 10),
                     repeats: int = 10, threads: int = 1) -> dict[str, Any]:
    """Median ms per frame of every runner (module docstring) at each people count, interleaved."""
    check_run_arguments(repeats)
    torch.set_num_threads(threads)
    rig = load_rig("builtin:shelf")
    family, family_origin = load_model(model)
    wide, wide_origin = load_model(reference)
    mine, theirs = family.config.to_dict(), wide.config.to_dict()
    if any(mine[key] != theirs[key] for key in ("space", "heatmap_geometry", "skeleton")):
        raise ValueError(f"--model: {family_origin} has another space or heatmap geometry than {wide_origin}")
    choice = choose_backend()
    official = FasterVoxelPose(replace(wide.config, cube_voxels=64))
    official.load_state_dict(copy.deepcopy(wide.state_dict()))
    rows = []
    with num_threads(threads):
        for n in people:
            truth = standing_people(n, np.random.default_rng(0))
            heatmaps = render_heatmaps([cam.project(truth.reshape(-1, 3))[0].reshape(n, 17, 2) for cam in rig],
                                       [wide.config.heatmap_geometry] * len(rig), sigma=3.0)
            runners = [_frame_runner("reference method (64^3, torch geometry, fp32)", official.eval(), rig, n,
                                     geometry="torch"),
                       _backend_runner(f"reference width ({choice.backend})", wide.eval(), rig, choice, threads),
                       _backend_runner(f"CPU family ({choice.backend})", family.eval(), rig, choice, threads),
                       _frame_runner("CPU family (torch fp32, rust geometry)", family.eval(), rig, None),
                       _pipeline_runner(f"CPU family ({choice.backend}), default output (gate, verification, "
                                        "refinement)", family.eval(), rig, choice, threads)]
            times: dict[str, list[float]] = {r.name: [] for r in runners}
            poses = {r.name: r.call(heatmaps) for r in runners}  # warm-up: tables, sessions
            for _ in range(repeats):
                for r in runners:
                    t0 = time.perf_counter()
                    r.call(heatmaps)
                    times[r.name].append(time.perf_counter() - t0)
            row: dict[str, Any] = {"people": n}
            for r in runners:
                error, hits = _truth_error_mm(poses[r.name], truth)
                row[r.name] = {"ms": 1e3 * statistics.median(times[r.name]), "people_found": int(len(poses[r.name])),
                               "true_people_found": hits, "mpjpe_mm": error}
            if threads >= 2:
                name = f"CPU family ({choice.backend}), default output, {threads} frame workers (throughput)"
                ms, found = _worker_throughput(family.eval(), rig, choice, heatmaps, threads, repeats)
                error, hits = _truth_error_mm(found, truth)
                row[name] = {"ms": ms, "people_found": int(len(found)), "true_people_found": hits, "mpjpe_mm": error}
            fast, slow = runners[2].name, runners[3].name
            row["family_fast_vs_slow_mm"] = _nearest_difference_mm(poses[fast], poses[slow])
            rows.append(row)
        machine = machine_summary()
    return {"machine": machine, "threads": threads, "backend": choice.backend, "why": choice.reason,
            "model": family_origin, "reference": wide_origin, "repeats": repeats, "rows": rows}


def _people(n: int) -> str:
    return "1 person" if n == 1 else f"{n} people"


def format_family(report: dict[str, Any]) -> str:
    rows = report["rows"]
    names = [k for k in rows[0] if isinstance(rows[0][k], dict)]
    official = names[0]
    lines = [f"Heatmaps to poses, Shelf rig (5 views), batch 1, {report['threads']} thread(s), median of "
             f"{report['repeats']} interleaved frames. {report['machine']}",
             f"backend: {report['backend']} ({report['why']})",
             f"CPU family: {report['model']}; reference width: {report['reference']}", "",
             "| runner | " + " | ".join(f"{_people(r['people'])}: ms (fps, x ref. method)" for r in rows) + " | growth 1 -> last |",
             "|---|" + "---:|" * (len(rows) + 1)]
    for name in names:
        cells = [f"{r[name]['ms']:.1f} ({1e3 / r[name]['ms']:.1f}, {r[official]['ms'] / r[name]['ms']:.1f}x)"
                 for r in rows]
        growth = rows[-1][name]["ms"] / rows[0][name]["ms"] - 1.0
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {100 * growth:+.0f} % |")
    lines.append("")
    lines.append("| runner | " + " | ".join(f"{_people(r['people'])}: people out (true found), MPJPE" for r in rows)
                 + " |")
    lines.append("|---|" + "---:|" * len(rows))
    for name in names:
        lines.append(f"| {name} | " + " | ".join(
            f"{r[name]['people_found']} ({r[name]['true_people_found']}), {r[name]['mpjpe_mm']:.1f} mm" for r in rows)
            + " |")
    lines.append("")
    lines.append(f"({official}: the reference width's 32^3 weights run at 64^3 cubes, to time the official "
                 "computation; its poses are not those of a model trained at 64^3.)")
    lines.append("CPU family, fast vs slow path, largest joint difference: " + ", ".join(
        f"{r['family_fast_vs_slow_mm']:.3f} mm ({_people(r['people'])})" for r in rows))
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", default="universal_cpu",
                        help="the CPU-family model: shipped name or checkpoint (default: universal_cpu)")
    parser.add_argument("--reference", default="universal", help="the reference-width model (default: universal)")
    parser.add_argument("--people", type=int, nargs="+", default=[1, 4, 10], help="people counts (1..10)")
    parser.add_argument("--repeats", type=int, default=10, help="timed frames per runner and people count")
    parser.add_argument("--threads", type=int, default=1, help="cores for the whole run (torch, onnxruntime, Rust)")
    parser.add_argument("--json", help="also write the report to this JSON file")


def run(args: argparse.Namespace) -> int:
    if any(not 1 <= n <= 10 for n in args.people):
        raise ValueError(f"--people: expected counts in 1..10, got {args.people}")
    if args.threads < 1:
        raise ValueError(f"--threads: expected >= 1, got {args.threads}")
    keep_freed_memory()  # as the infer command does: every runner's frames reuse freed memory
    report = family_benchmark(args.model, args.reference, tuple(args.people), args.repeats, args.threads)
    print(format_family(report))
    write_json(report, args.json)
    return 0
