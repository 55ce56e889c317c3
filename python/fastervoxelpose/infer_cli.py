"""``fastervoxelpose infer``: 3D poses from a rig and per-frame 2D evidence, streamed to JSONL.

    fastervoxelpose infer --rig Calib.toml --keypoints pose/ --skeleton body25b --model shelf --out poses.jsonl
    fastervoxelpose infer --config infer.yaml [--out other.jsonl]
    fastervoxelpose infer ... --backend onnx --onnx shelf_onnx/   # the networks in onnxruntime

A ``--config`` YAML file holds the same options by their long names (``rig: Calib.toml``,
``keypoints: pose/``, ``space-center: [0, 0, 1000]``); options on the command line win.
One input: ``--keypoints DIR`` (OpenPose JSON folders), ``--coco FILE.json``, ``--predictions
FILE.pkl`` (VoxelPose/mmpose 2D predictions) or ``--heatmaps FILE.npz``. See
:mod:`fastervoxelpose.inference` for the formats. ``--backend onnx`` runs the four networks in
onnxruntime (:class:`fastervoxelpose.onnx_backend.OnnxModel`, from a ``fastervoxelpose export
onnx`` folder) instead of torch; the heatmaps, the geometry (the Rust core), the tracker and the
JSONL are the same.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .inference import (KEYPOINT_SKELETONS, STREAM_TRACKING, InferenceModel, JsonlWriter, PoseArrays, adapt_model,
                        coco_frames, image_frames, load_model, load_onnx_model, npz_frames, onnx_providers,
                        openpose_frames, rig_geometry, run_inference, voxelpose_frames)
from .refine import REFINE_MODES
from .space import Space

log = logging.getLogger(__name__)

RIG_FORMATS = ("auto", "canonical", "panoptic", "voxelpose", "opencv", "pose2sim")
BACKENDS = ("torch", "onnx")
#: The best shipped model on every rig measured (docs/MODEL_ZOO.md); point it at your space with
#: --space-center / --space-size.
DEFAULT_MODEL = "universal"


def load_rig_arg(path: str, fmt: str = "auto", names: list[str] | None = None,
                 image_size: tuple[int, int] | None = None) -> Any:
    """The ``--rig`` file in ``--rig-format`` (``auto``: told apart by content)."""
    from . import rig_formats as rf

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"--rig: {p} does not exist")
    if fmt == "auto":
        return rf.load_rig(p, names=names, image_size=image_size)
    if fmt == "canonical":
        return rf.load_canonical(p)
    if fmt == "panoptic":
        if not names:
            raise ValueError("--rig-cameras: a Panoptic calibration needs the camera names (e.g. 00_03 00_06)")
        return rf.load_panoptic(p, names)
    if fmt == "voxelpose":
        return rf.load_voxelpose_json(p, image_size=image_size)
    if fmt == "opencv":
        return rf.load_opencv_yaml(p / "intri.yml", p / "extri.yml")
    if fmt == "pose2sim":
        return rf.load_pose2sim_toml(p)
    raise ValueError(f"--rig-format: expected one of {RIG_FORMATS}, got {fmt!r}")


def add_rig_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument("--rig", required=required, help="camera rig file (canonical/VoxelPose/Panoptic JSON, Pose2Sim "
                        "TOML, or a folder with intri.yml + extri.yml)")
    parser.add_argument("--rig-format", default="auto", choices=RIG_FORMATS, help="rig format (default: detected)")
    parser.add_argument("--rig-cameras", nargs="+", metavar="NAME", help="camera names (Panoptic: which cameras)")
    parser.add_argument("--image-size", nargs=2, type=int, metavar=("W", "H"),
                        help="image size of every camera, when the rig file lacks it (VoxelPose JSON)")


SOURCES = ("keypoints", "coco", "predictions", "heatmaps", "images")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE.yaml", help="options from a YAML file (long names as keys)")
    add_rig_arguments(parser, required=False)
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--keypoints", metavar="DIR", help="OpenPose JSON: one sub-folder per camera (named after the "
                     "cameras, or in rig order), one file per frame")
    src.add_argument("--coco", metavar="FILE", help="COCO keypoint JSON whose images name camera and frame")
    src.add_argument("--predictions", metavar="FILE", help="VoxelPose/mmpose 2D prediction pickle ({cam}_{frame})")
    src.add_argument("--heatmaps", metavar="FILE", help="npz: heatmaps (F, V, J, H, W), image_size, image_to_heatmap")
    src.add_argument("--images", metavar="DIR", help="images, one sub-folder per camera, through the PoseResNet-50 "
                     "backbone (--backbone)")
    parser.add_argument("--backbone", metavar="FILE", help="official PoseResNet-50 checkpoint for --images "
                        "(without it: random weights, for testing only)")
    parser.add_argument("--skeleton", default="body25", choices=KEYPOINT_SKELETONS,
                        help="skeleton of the keypoints (OpenPose BODY_25 / BODY_25B, COCO-17)")
    parser.add_argument("--model", help=f"shipped model name or checkpoint path (default: {DEFAULT_MODEL}; with "
                        "--onnx: the export's model, checked against --model when given)")
    parser.add_argument("--backend", default="torch", choices=BACKENDS,
                        help="run the networks in torch (default) or onnxruntime (pip install onnxruntime); same "
                             "JSONL. onnx without --onnx exports --model to a temporary folder for this run (about "
                             "1 s, never stale, nothing left behind); to reuse an export, write it once with "
                             "'fastervoxelpose export onnx --model NAME --out DIR' and pass --onnx DIR")
    parser.add_argument("--onnx", metavar="DIR", help="with --backend onnx: a folder written by 'fastervoxelpose "
                        "export onnx' (no torch model is loaded)")
    parser.add_argument("--out", help="poses JSONL, one line per frame (required)")
    parser.add_argument("--npz", help="also write poses/scores/ids/frames to this .npz")
    parser.add_argument("--pictures", metavar="DIR", help="write pictures of some frames to this folder")
    parser.add_argument("--picture-every", type=int, default=0, help="a picture every N frames (0: first frame only)")
    parser.add_argument("--space-center", nargs=3, type=float, metavar=("X", "Y", "Z"), help="capture-space centre, mm")
    parser.add_argument("--space-size", nargs=3, type=float, metavar=("X", "Y", "Z"), help="capture-space size, mm")
    parser.add_argument("--min-score", type=float, help="detection threshold (default: the model's)")
    parser.add_argument("--keypoint-min-score", type=float, default=0.1, help="drop 2D joints below this score")
    parser.add_argument("--sigma", type=float, default=3.0, help="Gaussian sigma of rendered heatmaps, heatmap px")
    parser.add_argument("--first", type=int, help="first frame number")
    parser.add_argument("--last", type=int, help="last frame number")
    parser.add_argument("--max-frames", type=int, help="at most this many frames")
    parser.add_argument("--refine", default="full", choices=REFINE_MODES,
                        help="multi-view verification and refinement of the network's poses with the 2D evidence: "
                             "full (default: ghosts dropped, joints re-triangulated, per-joint confidence), verify "
                             "(ghosts dropped, the network's joints), none (the network alone)")
    parser.add_argument("--no-track", action="store_true", help="write id null instead of track ids")
    parser.add_argument("--track-min-hits", type=int, default=STREAM_TRACKING.min_hits,
                        help="frames that confirm a track; its id is null before (default: %(default)s; 1: ids "
                             "at once, also for one-off false positives)")
    parser.add_argument("--track-max-misses", type=int, default=STREAM_TRACKING.max_misses,
                        help="missed frames that end a track (default: %(default)s)")
    parser.add_argument("--threads", type=int, help="torch intra-op threads (and onnxruntime's, with --backend onnx)")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda); with --backend onnx the "
                        "onnxruntime provider (cuda needs onnxruntime-gpu)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--rerun", action="store_true", help="also log the 3D poses to a Rerun viewer (rerun-sdk)")


def apply_config(args: argparse.Namespace, parser_defaults: dict[str, Any] | None = None) -> argparse.Namespace:
    """Fills options not given on the command line from ``args.config`` (YAML, long option
    names with ``-`` or ``_``), then checks the required ones."""
    if getattr(args, "config", None):
        import yaml  # type: ignore[import-untyped]

        path = Path(args.config)
        if not path.exists():
            raise FileNotFoundError(f"--config: {path} does not exist")
        doc = yaml.safe_load(path.read_text()) or {}
        if not isinstance(doc, dict):
            raise ValueError(f"--config: {path}: expected a mapping of option names to values")
        for key, value in doc.items():
            name = str(key).replace("-", "_")
            if not hasattr(args, name) or name == "config":
                raise ValueError(f"--config: {path}: unknown option {key!r}")
            current = getattr(args, name)
            default = (parser_defaults or {}).get(name)
            if current is None or current is False or current == default:
                setattr(args, name, value)
    if not args.rig:
        raise ValueError("--rig: required (on the command line or in --config)")
    if not args.out:
        raise ValueError("--out: required (on the command line or in --config)")
    given = [s for s in SOURCES if getattr(args, s)]
    if len(given) != 1:
        raise ValueError(f"--keypoints/--coco/--predictions/--heatmaps/--images: give exactly one, got {given or 'none'}")
    return args


_DEFAULTS: dict[str, Any] = {}


def build_space(model: Any, centre: list[float] | None, size: list[float] | None) -> Space | None:
    if centre is None and size is None:
        return None
    s = model.config.space
    return Space(tuple(size or s.size_mm), tuple(centre or s.center_mm), tuple(s.voxels))


def load_backend(args: argparse.Namespace) -> tuple[InferenceModel, str]:
    """The model of ``--backend``: the torch model of ``--model``, or its networks in onnxruntime
    (from ``--onnx DIR``, or exported from ``--model`` to a temporary folder for this run)."""
    if args.backend not in BACKENDS:
        raise ValueError(f"--backend: expected one of {BACKENDS}, got {args.backend!r}")
    if args.backend == "torch":
        if args.onnx:
            raise ValueError(f"--onnx: only read with --backend onnx, got --backend torch (add --backend onnx to run "
                             f"{args.onnx})")
        return load_model(args.model or DEFAULT_MODEL, args.device)
    threads = args.threads or 0
    if args.onnx:
        return load_onnx_model(args.onnx, args.model, args.device, threads)
    from .export_cli import export_onnx

    onnx_providers(args.device)  # onnxruntime and the device checked before the export
    spec = args.model or DEFAULT_MODEL
    torch_model, origin = load_model(spec)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fastervoxelpose-onnx-") as tmp:
        export_onnx(torch_model, tmp)
        model, _ = load_onnx_model(tmp, None, args.device, threads)  # the sessions hold the networks
    print(f"onnx: exported {origin} to a temporary folder in {time.perf_counter() - t0:.1f} s (to reuse an "
          f"export: fastervoxelpose export onnx --model {spec} --out DIR, then --onnx DIR)")
    return model, f"{origin} in onnxruntime ({args.device})"


def run(args: argparse.Namespace) -> int:
    if not _DEFAULTS:
        probe = argparse.ArgumentParser()
        add_arguments(probe)
        _DEFAULTS.update(vars(probe.parse_args([])))
    apply_config(args, _DEFAULTS)
    if args.threads:
        torch.set_num_threads(args.threads)
    rig = load_rig_arg(args.rig, args.rig_format, args.rig_cameras,
                       tuple(args.image_size) if args.image_size else None)
    if args.image_size:
        from dataclasses import replace

        from .cameras import CameraRig
        rig = CameraRig(tuple(replace(c, image_size=tuple(args.image_size)) for c in rig))
    model, origin = load_backend(args)
    space = build_space(model, args.space_center, args.space_size)
    window = dict(first=args.first, last=args.last, limit=args.max_frames)
    if args.heatmaps:
        count, geometry, frames = npz_frames(args.heatmaps, rig, model, **window)
    elif args.images:
        from .backbone import PoseResNet
        backbone = PoseResNet(num_joints=model.config.num_joints)
        if args.backbone:
            backbone.load_official(args.backbone)
        else:
            log.warning("--images without --backbone: the PoseResNet-50 has RANDOM weights (testing only)")
        backbone.to(args.device).eval()
        count, geometry, frames = image_frames(args.images, rig, model, backbone, **window)
    else:
        geometry = rig_geometry(model, rig)
        opts = dict(geometry=geometry, sigma=args.sigma, **window)
        if args.keypoints:
            count, frames = openpose_frames(args.keypoints, rig, model, args.skeleton,
                                            min_score=args.keypoint_min_score, **opts)
        elif args.coco:
            count, frames = coco_frames(args.coco, rig, model, "coco17" if args.skeleton == "body25" else args.skeleton,
                                        min_score=args.keypoint_min_score, **opts)
        else:
            count, frames = voxelpose_frames(args.predictions, rig, model, **opts)
    adapt_model(model, geometry, space, args.min_score)
    cfg = model.config
    print(f"model: {origin}, skeleton {cfg.skeleton} ({cfg.num_joints} joints), min score {cfg.min_score}")
    print(f"rig: {len(rig)} cameras {rig.names}, images {rig.image_sizes[0]}; heatmaps {cfg.heatmap_geometry.heatmap_size}")
    print(f"space: {cfg.space.size_mm} mm at {cfg.space.center_mm}, {cfg.space.voxels} voxels; {count} frames")
    if count == 0:
        raise ValueError("no frames to process (check the input and --first/--last)")

    arrays = PoseArrays() if args.npz else None
    pictures = Path(args.pictures) if args.pictures else None
    if pictures is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise ValueError("--pictures: needs matplotlib (pip install matplotlib)") from None
    written: list[Path] = []

    def picture_wanted(i: int) -> bool:
        return pictures is not None and (i == 0 if args.picture_every <= 0 else i % args.picture_every == 0)

    if args.track_min_hits < 1 or args.track_max_misses < 0:
        raise ValueError(f"--track-min-hits / --track-max-misses: expected >= 1 / >= 0, got {args.track_min_hits} / "
                         f"{args.track_max_misses}")
    tracking = dataclasses.replace(STREAM_TRACKING, min_hits=args.track_min_hits, max_misses=args.track_max_misses)
    progress = None
    if not args.no_progress and sys.stderr.isatty():
        from tqdm import tqdm  # type: ignore[import-untyped]
        progress = tqdm(total=count, unit="frame", file=sys.stderr)
    index = [0]
    with JsonlWriter(args.out) as writer:
        def on_result(result: Any, item: Any) -> None:
            writer.write(result.to_json())
            if arrays is not None:
                arrays.add(result)
            if args.rerun:
                from .viz import log_rerun
                log_rerun(rig, result.frame, np.stack([p.joints for p in result.people]) if result.people
                          else np.zeros((0, cfg.num_joints, 3)), cfg.skeleton)
            if picture_wanted(index[0]):
                from .viz import frame_pictures
                assert pictures is not None
                written.extend(frame_pictures(model, rig, item, result, pictures, images=item.images))
            index[0] += 1
            result.output = None

        stats = run_inference(model, rig, frames, on_result, track=not args.no_track, progress=progress,
                              tracker_config=tracking, refine=args.refine)
    if progress is not None:
        progress.close()
    if arrays is not None:
        arrays.save(args.npz, cfg.num_joints)
    print(stats.text())
    print(f"wrote {args.out}" + (f", {args.npz}" if args.npz else "") +
          (f", {len(written)} pictures in {pictures}" if written else ""))
    return 0
