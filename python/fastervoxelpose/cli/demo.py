"""``fastervoxelpose demo``: the shipped models end to end on real rigs shipped with the package.

Two parts, each writing poses JSONL and pictures to ``--out`` (default ``demo_out/``):

1. **shelf** -- the real Shelf calibration (5 cameras) with held-out real mocap people: poses of
   CMU mocap trial 131_03 (never used in training), placed in the Shelf space, projected into the
   five views and rendered as heatmaps (what a perfect 2D detector would give). Ground truth exists,
   so the Panoptic metrics (AP@25..150, MPJPE, recall) are printed.
2. **pose2sim** -- the real Pose2Sim calibration (4 portrait cameras) and 20 frames of real
   OpenPose BODY_25B detections of a person balancing on a beam (plus a bystander). No ground
   truth: a per-frame summary.

The model is the best shipped model for these rigs, ``universal`` (``fastervoxelpose.runtime.zoo``; else
``shelf``), or ``--model NAME|PATH``. Without any, an **untrained** model is used and every line
says so: it shows the pipeline, not results. The poses are verified and refined with each frame's
2D evidence (``--refine``, :mod:`fastervoxelpose.refine`).
"""

from __future__ import annotations

import argparse
import logging
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.validation import argument_names
from ..io.results import JsonlWriter
from ..io.sources import FrameInput, openpose_frames
from ..refine import REFINE_MODES
from ..runtime.inference import run_inference
from ..runtime.loading import adapt_model, load_model, rig_geometry

log = logging.getLogger(__name__)

PARTS = ("shelf", "pose2sim")


def _data(*parts: str) -> Path:
    return Path(str(resources.files("fastervoxelpose").joinpath("data", *parts)))


#: The shipped models the demo prefers, best first (docs/MODEL_ZOO.md: ``universal`` is ahead of
#: ``shelf`` on every rig measured).
DEMO_MODELS = ("universal", "shelf")
#: The Pose2Sim capture space (docs/cli.md): centre and size, mm.
POSE2SIM_SPACE = ((-900.0, 0.0, 800.0), (6000.0, 6000.0, 2000.0))


def demo_model(spec: str | None) -> tuple[Any, str, bool]:
    """(model, description, trained?)."""
    from ..runtime.zoo import available_models

    if spec:
        with argument_names({"spec": "--model"}):
            model, origin = load_model(spec)
        return model, origin, True
    for name in DEMO_MODELS:
        if name in available_models():
            model, origin = load_model(name)
            return model, origin, True
    from ..core.config import ModelConfig
    from ..models import FasterVoxelPose

    torch.manual_seed(0)
    log.warning("demo: no shipped model (%s) is installed; using an UNTRAINED model (results are meaningless)",
                ", ".join(DEMO_MODELS))
    return (FasterVoxelPose(ModelConfig.shelf(cube_voxels=32)).eval(),
            f"UNTRAINED fallback (no shipped {' or '.join(DEMO_MODELS)} weights installed)", False)


def shelf_scenes(frames: int, seed: int, space: Any) -> list[np.ndarray]:
    """``frames`` scenes of 2-4 held-out mocap people (``(P, 17, 3)`` mm) at random, separated
    positions and headings inside the Shelf space."""
    with np.load(_data("demo", "holdout_131_03_coco17.npz")) as z:
        pool = z["poses"].astype(np.float64)
    rng = np.random.default_rng(seed)
    centre = np.asarray(space.center_mm)
    scenes = []
    for _ in range(frames):
        n = int(rng.integers(2, 5))
        spots: list[np.ndarray] = []
        while len(spots) < n:
            xy = centre[:2] + rng.uniform(-1800, 1800, 2)
            if all(np.linalg.norm(xy - s) > 900 for s in spots):
                spots.append(xy)
        people = []
        for xy in spots:
            pose = pool[rng.integers(len(pool))]
            root = (pose[11] + pose[12]) / 2
            yaw = rng.uniform(-np.pi, np.pi)
            c, s = np.cos(yaw), np.sin(yaw)
            rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            local = (pose - [root[0], root[1], 0]) @ rot.T
            people.append(local + [xy[0], xy[1], 0])
        scenes.append(np.stack(people))
    return scenes


def _projections(rig: Any, poses: np.ndarray) -> list[np.ndarray]:
    """Per view ``(P, 17, 3)`` pixels + 1 (the perfect 2D detections the heatmaps are drawn from)."""
    out = []
    for cam in rig:
        px, ok = cam.project(poses.reshape(-1, 3))
        out.append(np.concatenate([px, ok[:, None].astype(float)], axis=1).reshape(len(poses), -1, 3))
    return out


def run_shelf(model: Any, out_dir: Path, frames: int, seed: int, pictures: bool, refine: str = "full"
              ) -> dict[str, Any]:
    from ..datasets.frame import heatmaps_from_poses
    from ..evaluation.metrics import PanopticAP
    from ..rigs.formats import load_rig
    from ..video.pictures import frame_pictures

    rig = load_rig("builtin:shelf")
    geometry = rig_geometry(model, rig)
    adapt_model(model, geometry)
    scenes = shelf_scenes(frames, seed, model.config.space)
    items = (FrameInput(i, heatmaps_from_poses(p, rig, [geometry] * len(rig)), _projections(rig, p), "coco17")
             for i, p in enumerate(scenes))
    ap = PanopticAP()
    lines: list[str] = []
    with JsonlWriter(out_dir / "shelf_poses.jsonl") as writer:
        def on(result: Any, item: FrameInput) -> None:
            writer.write(result.to_json())
            gt = scenes[result.frame]
            pred = np.stack([p.joints for p in result.people]) if result.people else np.zeros((0, 17, 3))
            ap.add_frame(pred, np.array([p.score for p in result.people]), gt, np.ones(gt.shape[:2]))
            err = ""
            if len(pred):
                from ..evaluation.metrics import mpjpe_matrix
                m = mpjpe_matrix(pred, gt)
                err = f", MPJPE of the best matches {np.mean(m.min(0)):.0f} mm"
            lines.append(f"  frame {result.frame:3d}: {len(gt)} people in the scene, {len(result.people)} found{err}")
            if pictures and result.frame == 0:
                frame_pictures(model, rig, item, result, out_dir / "shelf", truth=gt)
            result.output = None
        stats = run_inference(model, rig, items, on, refine=refine, keep_planes=pictures)
    print("\n".join(lines))
    metrics = ap.compute()
    print(f"  metrics over {frames} frames: AP@25 {metrics['ap@25']:.3f}  AP@50 {metrics['ap@50']:.3f}  "
          f"AP@100 {metrics['ap@100']:.3f}  AP@150 {metrics['ap@150']:.3f}  MPJPE {metrics['mpjpe@500']:.1f} mm  "
          f"recall@500 {metrics['recall@500']:.3f}")
    print(f"  {stats.text()}")
    return metrics


def run_pose2sim(model: Any, out_dir: Path, pictures: bool, refine: str = "full") -> int:
    from ..core.space import Space
    from ..rigs.formats import load_rig
    from ..video.pictures import frame_pictures

    base = _data("demo", "pose2sim")
    rig = load_rig(base / "Calib_qualisys.toml")
    geometry = rig_geometry(model, rig)
    centre, size = POSE2SIM_SPACE
    model.adapt(Space(size, centre, model.config.space.voxels), geometry, regrid=True)
    count, items = openpose_frames(base / "pose", rig, model, "body25b", geometry=geometry)
    lines: list[str] = []
    with JsonlWriter(out_dir / "pose2sim_poses.jsonl") as writer:
        def on(result: Any, item: FrameInput) -> None:
            writer.write(result.to_json())
            # a track's first frames have no id yet (the tracker's min_hits): "new"
            desc = ", ".join(f"{'new' if p.id is None else f'#{p.id}'} at ({p.joints[11:13, 0].mean():.0f}, "
                             f"{p.joints[11:13, 1].mean():.0f}) mm score {p.score:.2f}" for p in result.people)
            lines.append(f"  frame {result.frame:3d}: {len(result.people)} people" + (f": {desc}" if desc else ""))
            if pictures and result.frame == 0:
                frame_pictures(model, rig, item, result, out_dir / "pose2sim")
            result.output = None
        stats = run_inference(model, rig, items, on, refine=refine, keep_planes=pictures)
    print("\n".join(lines))
    print(f"  {stats.text()}")
    return count


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo_out", help="output folder (poses JSONL and pictures)")
    parser.add_argument("--model", help="shipped model name or checkpoint path (default: the shipped 'universal' "
                        "model, else 'shelf')")
    parser.add_argument("--refine", default="full", choices=REFINE_MODES,
                        help="verification and refinement with the 2D evidence (default: full; none: the network "
                             "alone)")
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS), help="which parts to run")
    parser.add_argument("--frames", type=int, default=10, help="Shelf frames (scenes of held-out mocap people)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the Shelf scenes")
    parser.add_argument("--no-pictures", action="store_true", help="skip the pictures")
    parser.add_argument("--threads", type=int, help="torch intra-op threads")


def run(args: argparse.Namespace) -> int:
    from ..core.allocator import keep_freed_memory

    t0 = time.perf_counter()
    keep_freed_memory()  # as infer: every frame allocates the same large arrays again
    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pictures = not args.no_pictures
    if pictures:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("pictures skipped: matplotlib is not installed (pip install matplotlib)")
            pictures = False
    model, origin, trained = demo_model(args.model)
    print(f"model: {origin}")
    if not trained:
        print("  NOTE: untrained weights -- the pipeline runs end to end, the poses are not meaningful")
    if "shelf" in args.parts:
        print(f"[shelf] real Shelf calibration (5 cameras, 1032x776), {args.frames} frames of held-out real mocap "
              "people (CMU trial 131_03) rendered as perfect 2D heatmaps")
        run_shelf(model, out, args.frames, args.seed, pictures, args.refine)
    if "pose2sim" in args.parts:
        print("[pose2sim] real Pose2Sim calibration (4 portrait cameras, 1088x1920) and real OpenPose BODY_25B "
              "detections, 20 frames")
        run_pose2sim(model, out, pictures, args.refine)
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    print(f"wrote to {out}/: {', '.join(files)}")
    print(f"demo done in {time.perf_counter() - t0:.1f} s")
    return 0
