"""``fastervoxelpose bench pipeline``: serial against pipelined frames per second on a shipped model."""

from __future__ import annotations

import argparse
import time
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np
import torch

from ..core.cameras import CameraRig
from ..evaluation.tracking import clear_mot
from ..io.sources import FrameInput
from ..models import FasterVoxelPose
from ..runtime.loading import adapt_model, load_model, rig_geometry
from ..runtime.pipeline import InferenceStats, Pipeline, PipelineResult
from ..runtime.zoo import model_rig


# --- benchmark ------------------------------------------------------------------------------------
def _bench_sequence(model: FasterVoxelPose, rig: CameraRig, frames: int, people: int, seed: int
                    ) -> tuple[Callable[[int], FrameInput], np.ndarray]:
    """A walking sequence (tracking_eval) moved to the model's space: (frame t -> its clean
    rendered heatmaps, ground truth)."""
    from ..datasets.frame import heatmaps_from_poses
    from ..evaluation.tracking import SequenceConfig, load_trajectories, make_sequence

    if model.config.skeleton != "coco17":
        raise ValueError(f"--model: the benchmark renders coco17 people; the model is {model.config.skeleton}")
    rng = np.random.default_rng(seed)
    gt = make_sequence(load_trajectories(), SequenceConfig(people=people, frames=frames, min_presence=1.0,
                                                           crossing_radius_mm=500.0), rng)
    gt[..., :2] += np.asarray(model.config.space.center_mm)[:2]
    geometry = rig_geometry(model, rig)

    def render(t: int) -> FrameInput:
        present = gt[t][np.isfinite(gt[t]).all(axis=(1, 2))]
        return FrameInput(t, heatmaps_from_poses(present, rig, [geometry] * len(rig)).astype(np.float32))
    return render, gt


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", default="shelf", help="shipped model name (default: shelf)")
    parser.add_argument("--frames", type=int, default=30, help="frames of the sequence (default: 30)")
    parser.add_argument("--people", type=int, default=3, help="people walking (default: 3)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default: 1)")
    parser.add_argument("--repeats", type=int, default=2, help="alternating repeats of both modes (default: 2)")
    parser.add_argument("--rate", type=float, default=0.0,
                        help="arrival rate of the latency runs, frames/s (default: 0.8 x the serial frames/s)")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    for name in ("frames", "people", "threads", "repeats"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}: expected a positive integer, got {getattr(args, name)}")
    torch.set_num_threads(args.threads)
    model, where = load_model(args.model)
    rig = model_rig(args.model)
    adapt_model(model, rig_geometry(model, rig))
    render, gt = _bench_sequence(model, rig, args.frames, args.people, args.seed)
    frames = [render(t) for t in range(args.frames)]
    print(f"{where}, {len(rig)} views, heatmaps {model.config.heatmap_geometry.heatmap_size}, {args.frames} frames "
          f"of {args.people} walking people; torch threads {args.threads}, rayon threads "
          f"{_rayon_threads()}")
    modes = {"serial (overlap=False)": False, "pipelined (overlap=True)": True}
    sources: dict[str, Callable[[], Iterable[FrameInput]]] = {
        "heatmaps ready": lambda: frames,
        "heatmaps rendered by the source": lambda: (render(t) for t in range(args.frames))}
    outputs: dict[str, list[PipelineResult]] = {}
    serial = 0.0
    for source_name, source in sources.items():
        results: dict[str, list[InferenceStats]] = {name: [] for name in modes}
        for _ in range(args.repeats):
            for name, overlap in modes.items():
                with Pipeline(model, rig, overlap=overlap) as pipe:
                    outputs[name] = list(pipe.run(source()))
                    results[name].append(pipe.stats)
        best = {name: max(runs, key=lambda s: s.fps) for name, runs in results.items()}
        for name, stats in best.items():
            print(f"{source_name}, {name}: best of {args.repeats}: {stats.text()}")
        s_fps, p_fps = (b.fps for b in best.values())
        serial = serial or s_fps
        print(f"{source_name}: overlap gain {p_fps / s_fps:.2f}x frames/s")
    a, b = outputs.values()
    same = all(torch.equal(x.output.poses, y.output.poses) and [p.id for p in x.people] == [p.id for p in y.people]
               for x, y in zip(a, b))
    print(f"pipelined results identical to serial: {same}")
    mot = clear_mot(gt, [([p.id for p in r.people], np.stack([p.joints for p in r.people]) if r.people
                          else np.zeros((0, gt.shape[2], 3))) for r in b])
    print(f"tracking on the model's output: {mot.id_switches} id switches, {mot.misses} misses, "
          f"{mot.false_positives} false positives, MOTA {mot.mota:.3f}, MOTP {mot.motp_mm:.1f} mm over "
          f"{mot.ground_truth} person-frames (closest approach {mot.min_separation_mm:.0f} mm)")
    rate = args.rate if args.rate > 0 else 0.8 * serial
    for name, overlap in (("serial", False), ("pipelined", True)):
        with Pipeline(model, rig, overlap=overlap) as pipe:
            for _ in pipe.run(_paced(frames, rate)):
                pass
            print(f"{name}, frames arriving at {rate:.2f} frames/s: {pipe.stats.text()}")
    return 0


def _paced(frames: Sequence[FrameInput], rate: float) -> Iterator[FrameInput]:
    """``frames`` handed over at ``rate`` frames/s (a camera): each when it is due, not earlier."""
    start = time.perf_counter()
    for i, f in enumerate(frames):
        delay = start + i / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        yield f


def _rayon_threads() -> str:
    import os
    return os.environ.get("RAYON_NUM_THREADS", f"default ({os.cpu_count()} cores)")
