"""``fastervoxelpose infer``: 3D poses from a rig and per-frame 2D evidence, streamed to JSONL.

    fastervoxelpose infer --rig Calib.toml --keypoints pose/ --skeleton body25b --model shelf --out poses.jsonl
    fastervoxelpose infer --config infer.yaml [--out other.jsonl]
    fastervoxelpose infer ... --backend onnx --onnx shelf_onnx/   # the networks in onnxruntime
    fastervoxelpose infer --rig Calib.toml --videos videos/ --fps 30 --out poses.jsonl --export trc bvh

A ``--config`` YAML file holds the same options by their long names (``rig: Calib.toml``,
``keypoints: pose/``, ``space-center: [0, 0, 1000]``); options on the command line win.
One input: ``--keypoints DIR`` (OpenPose JSON folders), ``--coco FILE.json``, ``--predictions
FILE.pkl`` (VoxelPose/mmpose 2D predictions), ``--heatmaps FILE.npz``, ``--images DIR`` or ``--videos
DIR`` (2D detection through rtmlib; with ``--smooth``, ``--export``, ``--overlay``, ``--rrd``:
:mod:`fastervoxelpose.cli.infer_outputs`). See
:mod:`fastervoxelpose.runtime.inference` for the formats. ``--backend onnx`` runs the four networks in
onnxruntime (:class:`fastervoxelpose.runtime.onnx.OnnxModel`, from a ``fastervoxelpose export
onnx`` folder) instead of torch; the heatmaps, the geometry (the Rust core), the tracker and the
JSONL are the same.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.cameras import CameraRig
from ..core.allocator import keep_freed_memory
from ..core.kernels import set_num_threads as set_core_threads
from ..core.space import Space
from ..core.validation import argument_names
from ..io.results import JsonlWriter, PoseArrays
from ..io.sources import KEYPOINT_SKELETONS, coco_frames, image_frames, npz_frames, openpose_frames, voxelpose_frames
from ..refine import REFINE_MODES
from ..rigs.formats import RIG_FORMATS, load_rig
from ..runtime.inference import STREAM_TRACKING, run_inference
from ..models import FasterVoxelPose
from ..runtime.backend import BackendChoice, cached_onnx_export, choose_backend
from ..runtime.frame_workers import FrameWorkers
from ..runtime.loading import InferenceModel, adapt_model, load_model, load_onnx_model, onnx_providers, rig_geometry
from . import infer_outputs

log = logging.getLogger(__name__)

BACKENDS = ("auto", "torch", "onnx")
#: The best shipped model on every rig measured (docs/MODEL_ZOO.md); point it at your space with
#: --space-center / --space-size.
DEFAULT_MODEL = "universal"


def load_rig_arg(path: str, fmt: str = "auto", names: list[str] | None = None,
                 image_size: tuple[int, int] | None = None) -> CameraRig:
    """The ``--rig`` (a file or ``builtin:<name>``) in ``--rig-format``, errors worded with the options."""
    with argument_names({"path": "--rig", "format": "--rig-format", "names": "--rig-cameras"}):
        return load_rig(path, names=names, image_size=image_size, format=fmt)


def add_rig_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument("--rig", required=required, help="camera rig file (canonical/VoxelPose/Panoptic JSON, Pose2Sim "
                        "TOML, or a folder with intri.yml + extri.yml)")
    parser.add_argument("--rig-format", default="auto", choices=RIG_FORMATS, help="rig format (default: detected)")
    parser.add_argument("--rig-cameras", nargs="+", metavar="NAME", help="camera names (Panoptic: which cameras)")
    parser.add_argument("--image-size", nargs=2, type=int, metavar=("W", "H"),
                        help="image size of every camera, when the rig file lacks it (VoxelPose JSON)")


SOURCES = ("keypoints", "coco", "predictions", "heatmaps", "images", "videos")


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
                        help="skeleton of the keypoints (OpenPose BODY_25 / BODY_25B, COCO-17, HALPE_26, "
                        "COCO-WholeBody body+feet)")
    parser.add_argument("--model", help=f"shipped model name or checkpoint path (default: {DEFAULT_MODEL}; with "
                        "--onnx: the export's model, checked against --model when given)")
    parser.add_argument("--backend", default="auto", choices=BACKENDS,
                        help="where the networks run; same JSONL. auto (default): chosen from this machine - torch "
                             "with bf16 CNNs on a CPU with AMX, onnxruntime on other CPUs where it is "
                             "installed, torch on a GPU (the header says which and why). onnx without --onnx "
                             "exports --model once into the export cache ($FASTERVOXELPOSE_CACHE, else "
                             "~/.cache/fastervoxelpose; keyed by the weights, never stale)"),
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
    parser.add_argument("--frame-pattern", metavar="REGEX", help="where the frame number is in the file names: a "
                        "regular expression with one group, searched in each name (default: the number that "
                        "changes from file to file, see docs/cli.md)")
    parser.add_argument("--resume", action="store_true", help="continue an interrupted run: keep the frames already "
                        "in --out and append the rest")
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
    parser.add_argument("--threads", type=int, help="cores for the whole run: the networks' threads (torch, or "
                        "onnxruntime with --backend onnx) and the Rust core's (default: every core)")
    parser.add_argument("--parallel", choices=PARALLEL_MODES, default="auto",
                        help="how the --threads cores share the work: frames (one worker process of one thread per "
                        "core, frames in flight: the most frames/s), threads (one process, every core in each "
                        "frame: the lowest latency), auto (default: frames on a CPU for runs of at least "
                        f"{MIN_WORKER_FRAMES} frames of keypoints or heatmaps without --pictures, else threads)")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda); with --backend onnx the "
                        "onnxruntime provider (cuda needs onnxruntime-gpu)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--rerun", action="store_true", help="also log the 3D poses to a Rerun viewer (rerun-sdk)")
    infer_outputs.add_arguments(parser, src)


def apply_config(args: argparse.Namespace, parser_defaults: dict[str, Any] | None = None) -> argparse.Namespace:
    """Fills options not given on the command line from ``args.config`` (YAML, long option
    names with ``-`` or ``_``, values converted and checked as on the command line), then checks
    the required ones. An option written on the command line wins even when its value equals
    the default (``args.argv``, the command's arguments, tells which were written; without it,
    a value equal to the default counts as not given)."""
    if getattr(args, "config", None):
        from .validation import given_options, read_yaml_options, typed_option

        path = Path(args.config)
        doc = read_yaml_options(path)
        argv = getattr(args, "argv", None)
        given = given_options(add_arguments, argv) if argv is not None else None
        probe = argparse.ArgumentParser(add_help=False)
        add_arguments(probe)
        actions = {a.dest: a for a in probe._actions}
        for key, value in doc.items():
            name = str(key).replace("-", "_")
            if name not in actions or name == "config":
                raise ValueError(f"--config: {path}: unknown option {key!r}")
            value = typed_option(actions[name], value, f"--config: {path}: {key}")
            current = getattr(args, name)
            default = (parser_defaults or {}).get(name)
            if given is not None:
                if name not in given:
                    setattr(args, name, value)
            elif current is None or current is False or current == default:
                setattr(args, name, value)
    if not args.rig:
        raise ValueError("--rig: required (on the command line or in --config)")
    if not args.out:
        raise ValueError("--out: required (on the command line or in --config)")
    given_sources = [s for s in SOURCES if getattr(args, s)]
    if len(given_sources) != 1:
        raise ValueError("--keypoints/--coco/--predictions/--heatmaps/--images/--videos: give exactly one, got "
                         f"{given_sources or 'none'}")
    return args


_DEFAULTS: dict[str, Any] = {}


def build_space(model: Any, centre: list[float] | None, size: list[float] | None) -> Space | None:
    """The ``--space-center`` / ``--space-size`` space, or None for the model's. A new size keeps
    the model's voxel size (the networks learned its spacing): the voxel counts follow the size,
    rounded to a multiple of 4 (at least 8) as the networks need."""
    if centre is None and size is None:
        return None
    s = model.config.space
    if size is None:
        return Space(tuple(s.size_mm), tuple(centre), tuple(s.voxels))  # type: ignore[arg-type]
    spacing = [side / max(n - 1, 1) for side, n in zip(s.size_mm, s.voxels)]
    voxels = tuple(max(8, 4 * round((side / step + 1) / 4)) for side, step in zip(size, spacing))
    return Space(tuple(size), tuple(centre or s.center_mm), voxels)  # type: ignore[arg-type]


def load_backend(args: argparse.Namespace) -> tuple[InferenceModel, str]:
    """The model of ``--backend``: the torch model of ``--model``, or its networks in onnxruntime
    (from ``--onnx DIR``, or exported from ``--model`` into the export cache); ``auto`` chooses
    (:func:`fastervoxelpose.runtime.backend.choose_backend`) and says why."""
    if args.backend not in BACKENDS:
        raise ValueError(f"--backend: expected one of {BACKENDS}, got {args.backend!r}")
    if args.backend == "auto":
        choice = choose_backend(args.device) if not args.onnx else BackendChoice("onnx", False, "--onnx given")
        print(f"backend: {'onnxruntime' if choice.backend == 'onnx' else 'torch'}"
              f"{' (bf16 CNNs)' if choice.bf16 else ''}, chosen for this machine: {choice.reason}")
        args = argparse.Namespace(**{**vars(args), "backend": choice.backend})
        if choice.bf16:
            model, origin = load_backend(args)
            assert isinstance(model, FasterVoxelPose)
            return model.optimize_for_inference(bf16=True), f"{origin}, bf16 CNNs"
    if args.backend == "torch":
        if args.onnx:
            raise ValueError(f"--onnx: only read with --backend onnx, got --backend torch (add --backend onnx to run "
                             f"{args.onnx})")
        return load_model(args.model or DEFAULT_MODEL, args.device)
    threads = args.threads or 0
    if args.onnx:
        return load_onnx_model(args.onnx, args.model, args.device, threads)
    onnx_providers(args.device)  # onnxruntime and the device checked before the export
    spec = args.model or DEFAULT_MODEL
    torch_model, origin = load_model(spec)
    t0 = time.perf_counter()
    folder, cached = cached_onnx_export(torch_model)
    model, _ = load_onnx_model(folder, None, args.device, threads)
    print(f"onnx: {'the cached export' if cached else 'exported'} {folder} ({time.perf_counter() - t0:.1f} s)")
    return model, f"{origin} in onnxruntime ({args.device})"


#: ``--parallel``; and the shortest run for which ``auto`` starts frame workers: starting them
#: (a fresh interpreter each, the model copied in) takes ~2-3 s on the 2-core AMD EPYC, which a
#: run of this many frames wins back (docs/PERFORMANCE.md)
PARALLEL_MODES = ("auto", "frames", "threads")
MIN_WORKER_FRAMES = 200


def frame_workers(args: argparse.Namespace, count: int, pictures: bool) -> tuple[int, str]:
    """How many frame worker processes ``--parallel`` and ``--threads`` give this run (0: none,
    the frames run here), and why."""
    import os

    cores = args.threads or len(os.sched_getaffinity(0))
    if args.parallel == "threads":
        return 0, "--parallel threads"
    if args.device != "cpu":
        if args.parallel == "frames":
            raise ValueError(f"--parallel frames: runs on the CPU, got --device {args.device}")
        return 0, f"--device {args.device}"
    if pictures:
        if args.parallel == "frames":
            raise ValueError("--parallel frames: --pictures needs the network outputs, which stay in the workers; "
                             "use --parallel threads")
        return 0, "--pictures"
    if args.parallel == "frames":
        return cores, "--parallel frames"
    source = next((f"--{name}" for name in ("images", "videos") if getattr(args, name, None)), None)
    if source is not None:  # the 2D network runs in this process: it needs the cores, not the workers
        return 0, f"{source}: the 2D network runs in this process"
    if cores < 2:
        return 0, "one core"
    if count < MIN_WORKER_FRAMES:
        return 0, f"{count} frames (auto starts workers from {MIN_WORKER_FRAMES})"
    return cores, f"auto: {cores} cores, {count} frames"


#: Exit codes of ``infer``: done, an error in the inputs or options (printed as one line),
#: interrupted by Ctrl-C (SIGINT) or SIGTERM (the frames done are written; ``--resume`` continues).
EXIT_OK, EXIT_ERROR, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 2, 130, 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is (exit code 143 instead of 130)."""


def _input_paths(args: argparse.Namespace) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """(the input files, the input folders) named by the options, for the output checks."""
    files = [(f"--{n.replace('_', '-')}", getattr(args, n)) for n in
             ("rig", "config", "coco", "predictions", "heatmaps", "backbone", "model")
             if getattr(args, n, None)]
    folders = [(f"--{n}", getattr(args, n)) for n in ("keypoints", "images", "onnx") if getattr(args, n, None)]
    if args.rig and Path(args.rig).is_dir():
        folders.append(("--rig", args.rig))
    return files, folders


def check_outputs(args: argparse.Namespace) -> None:
    """``--out`` / ``--npz`` / ``--pictures`` can be written and touch no input (before any work)."""
    from .validation import check_output_path

    files, folders = _input_paths(args)
    check_output_path("--out", args.out, files, folders)
    if args.npz:
        if Path(args.npz).resolve() == Path(args.out).resolve():
            raise ValueError(f"--npz: {args.npz} is also --out; give two different files")
        check_output_path("--npz", args.npz, files + [("--out", args.out)], folders)
    if args.pictures:
        p = Path(args.pictures)
        if p.exists() and not p.is_dir():
            raise ValueError(f"--pictures: {p} is a file; expected a folder")
        for name, folder in folders:
            if Path(folder).is_dir() and Path(folder).resolve() in [p.resolve(), *p.resolve().parents]:
                raise ValueError(f"--pictures: {p} lies inside the input folder of {name} ({folder})")


def check_rig_for_inference(rig: Any, space: Space, rig_arg: str) -> None:
    """Runs the rig check (:func:`fastervoxelpose.rigs.check.check_rig`) on the space inference
    uses: its warnings are logged, its errors stop the run before any frame is read."""
    from ..rigs.check import check_rig

    report = check_rig(rig, space)
    if report.errors:
        raise ValueError(f"--rig: {rig_arg}: " + "; ".join(report.errors) +
                         f" (full report: fastervoxelpose calib check --rig {rig_arg})")


def killed_partials(out: str | Path) -> list[Path]:
    """Temporary outputs of ``out`` left by ``infer`` runs that were killed (SIGKILL, a crash of
    the machine): ``.<name>.partial-<pid>`` whose process is gone, newest first."""
    import os

    out = Path(out)
    found = []
    for p in out.parent.glob(f".{out.name}.partial-*"):
        pid = p.name.rsplit("-", 1)[-1]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # a run still writing it
        except ProcessLookupError:
            found.append(p)
        except PermissionError:
            continue
    return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)


def resumed_frames(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[Path]]:
    """The frames of an interrupted run that ``--resume`` keeps (none without ``--resume``):
    those of ``--out``, or of a temporary output left by a killed run when it is newer; and the
    killed runs' temporary files (removed once the new output is in place). Without ``--resume``
    a killed run's file is reported and left alone."""
    from ..io.results import read_jsonl

    out = Path(args.out)
    partials = killed_partials(out)
    if not args.resume:
        if partials:
            log.warning("%s: left by an infer run that was killed; --resume continues from it", partials[0])
        return [], []
    source = out if out.is_file() else None
    if partials and (source is None or partials[0].stat().st_mtime > out.stat().st_mtime):
        source = partials[0]
    if source is None:
        log.warning("--resume: %s does not exist yet; starting from the first frame", out)
        return [], partials
    try:
        docs = read_jsonl(source)
    except (UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"--resume: {source} is not a poses JSONL written by infer ({exc})") from None
    frames = [d.get("frame") if isinstance(d, dict) else None for d in docs]
    numbers = [f for f in frames if isinstance(f, int)]
    if len(numbers) != len(frames) or any(b <= a for a, b in zip(numbers, numbers[1:])):
        raise ValueError(f"--resume: {source} is not a poses JSONL written by infer (frame numbers missing or not "
                         "increasing)")
    if source != out:
        log.info("--resume: continuing from %s, left by a killed run (%d frames)", source, len(docs))
    return docs, partials


def _install_sigterm() -> Any:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def on_term(signum: int, frame: Any) -> None:
        raise Terminated()
    return signal.signal(signal.SIGTERM, on_term)


def option_names(args: argparse.Namespace) -> dict[str, str]:
    """The options under which ``infer`` hands its values to the library's arguments, for
    :func:`~fastervoxelpose.core.validation.argument_names` (errors worded with the options)."""
    names = {"spec": "--model", "model": "--model", "folder": "--onnx", "device": "--device",
             "load_onnx_model": "--backend onnx", "backbone": "--backbone", "frame_pattern": "--frame-pattern",
             "skeleton": "--skeleton", "rig": "--rig"}
    for option, argument in (("keypoints", "root"), ("images", "root"), ("heatmaps", "path"), ("coco", "path"),
                             ("predictions", "path")):
        if getattr(args, option, None):
            names[argument] = "--" + option
    return names


def run(args: argparse.Namespace) -> int:
    """``infer``: checks every option, file and the rig first, then streams the frames to a
    temporary file renamed over ``--out`` at the end (or at Ctrl-C / SIGTERM, with the frames
    done, exit 130 / 143). Library errors come worded with the options (:func:`option_names`).
    Returns the exit code."""
    with argument_names(option_names(args)):
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from .validation import check_device, check_infer_options

    if not _DEFAULTS:
        probe = argparse.ArgumentParser()
        add_arguments(probe)
        _DEFAULTS.update(vars(probe.parse_args([])))
    apply_config(args, _DEFAULTS)
    check_infer_options(args)
    infer_outputs.StreamOutputs.check(args)  # --export/--smooth/--overlay/--rrd options, before loading anything
    if args.backend in ("auto", "torch"):
        check_device(args.device)
    check_outputs(args)
    # Frame workers start now, before this process loads anything: they take ~2 s to start (a
    # fresh interpreter each), beside this process's own loading, and wait for the model
    # (runtime/frame_workers.py).
    planned = frame_workers(args, MIN_WORKER_FRAMES, bool(args.pictures))[0]
    pool = FrameWorkers(planned) if planned else None
    try:
        return _infer(args, pool)
    finally:
        if pool is not None:
            pool.close()


def _infer(args: argparse.Namespace, pool: FrameWorkers | None) -> int:
    """The rest of :func:`_run`, with the frame workers it started (None: none)."""
    import signal

    from .validation import PendingFile

    keep_freed_memory()  # every frame allocates the same large arrays again (core/allocator.py)
    if args.threads:  # one budget: the networks (torch/OpenMP) and the Rust core take turns on the same cores
        torch.set_num_threads(args.threads)
        set_core_threads(args.threads)
    rig = load_rig_arg(args.rig, args.rig_format, args.rig_cameras,
                       tuple(args.image_size) if args.image_size else None)
    if args.image_size:
        from dataclasses import replace

        rig = CameraRig(tuple(replace(c, image_size=tuple(args.image_size)) for c in rig))
    model, origin = load_backend(args)
    space = build_space(model, args.space_center, args.space_size)
    check_rig_for_inference(rig, space or model.config.space, args.rig)
    done, leftovers = resumed_frames(args)
    first, limit = args.first, args.max_frames
    if done:
        first = max(done[-1]["frame"] + 1, args.first if args.first is not None else done[-1]["frame"] + 1)
        limit = None if args.max_frames is None else args.max_frames - len(done)
    window = dict(first=first, last=args.last, limit=limit)
    video_fps = None
    if limit is not None and limit <= 0:
        print(f"--resume: {args.out} already holds {len(done)} frames (--max-frames {args.max_frames}); nothing to do")
        return EXIT_OK
    if args.heatmaps:
        count, geometry, frames = npz_frames(args.heatmaps, rig, model, **window)
    elif args.images:
        from ..models.backbone import PoseResNet
        backbone = PoseResNet(num_joints=model.config.num_joints)
        if args.backbone:
            backbone.load_official(args.backbone)
        else:
            log.warning("--images without --backbone: the PoseResNet-50 has RANDOM weights (testing only)")
        backbone.to(args.device).eval()
        count, geometry, frames = image_frames(args.images, rig, model, backbone, frame_pattern=args.frame_pattern,
                                               **window)
    elif args.videos:
        geometry = rig_geometry(model, rig)
        count, frames, video_fps = infer_outputs.open_video_frames(args, rig, model, geometry, window)
    else:
        geometry = rig_geometry(model, rig)
        # frame workers render the keypoints themselves, beside their networks
        opts = dict(geometry=geometry, sigma=args.sigma, defer_rendering=pool is not None, **window)
        if args.keypoints:
            count, frames = openpose_frames(args.keypoints, rig, model, args.skeleton,
                                            min_score=args.keypoint_min_score, frame_pattern=args.frame_pattern,
                                            **opts)
        elif args.coco:
            count, frames = coco_frames(args.coco, rig, model, "coco17" if args.skeleton == "body25" else args.skeleton,
                                        min_score=args.keypoint_min_score, frame_pattern=args.frame_pattern, **opts)
        else:
            count, frames = voxelpose_frames(args.predictions, rig, model, **opts)
    adapt_model(model, geometry, space, args.min_score)
    cfg = model.config
    spacing = [side / max(n - 1, 1) for side, n in zip(cfg.space.size_mm, cfg.space.voxels)]
    print(f"model: {origin}, skeleton {cfg.skeleton} ({cfg.num_joints} joints), min score {cfg.min_score}")
    print(f"rig: {len(rig)} cameras {rig.names}, images {rig.image_sizes[0]}; heatmaps {cfg.heatmap_geometry.heatmap_size}")
    print(f"space: {cfg.space.size_mm} mm at {cfg.space.center_mm}, {cfg.space.voxels} voxels "
          f"({' x '.join(f'{v:.0f}' for v in spacing)} mm); {count} frames"
          + (f" (resuming after frame {done[-1]['frame']}: {len(done)} frames kept)" if done else ""))
    if count == 0:
        if done:
            print(f"--resume: {args.out} already holds every frame ({len(done)}); nothing to do")
            return EXIT_OK
        raise ValueError("no frames to process (check the input and --first/--last)")
    stream = infer_outputs.StreamOutputs.open(args, rig, cfg.skeleton, video_fps)

    arrays = PoseArrays() if args.npz else None
    pictures = Path(args.pictures) if args.pictures else None
    if pictures is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise ValueError("--pictures: needs matplotlib (pip install matplotlib)") from None
    written: list[Path] = []

    workers, why = frame_workers(args, count, pictures is not None)
    if workers and pool is not None:
        print(f"parallel: {workers} frame worker processes of one thread each ({why})")
        torch.set_num_threads(1)  # this process reads and tracks; the workers have the cores
        set_core_threads(1)
    elif pool is not None:
        pool.close()  # not needed after all (a short run): the cores are this process's

    def picture_wanted(i: int) -> bool:
        return pictures is not None and (i == 0 if args.picture_every <= 0 else i % args.picture_every == 0)

    tracking = dataclasses.replace(STREAM_TRACKING, min_hits=args.track_min_hits, max_misses=args.track_max_misses)
    check_resumed(done, cfg, args.out)
    tracker = None if args.no_track else replay_tracker(done, cfg, tracking)
    progress = None
    if not args.no_progress and sys.stderr.isatty():
        from tqdm import tqdm  # type: ignore[import-untyped]
        progress = tqdm(total=count, unit="frame", file=sys.stderr)
    index = [0]
    out_file = PendingFile(args.out, "--out")
    try:
        npz_file = PendingFile(args.npz, "--npz") if args.npz else None
    except ValueError:
        stream.close()
        out_file.discard()
        raise
    previous_term = _install_sigterm()
    interrupted: KeyboardInterrupt | None = None
    stats = None
    try:
        with JsonlWriter(out_file.temp) as writer:
            for doc in done:
                writer.write(doc)
                stream.keep_done(doc)
                if arrays is not None:
                    arrays.add_json(doc)

            def on_result(result: Any, item: Any) -> None:
                stream.on_result(result, item)  # --smooth, --overlay, --rrd/--rerun, and the raw tracks for --export
                if arrays is not None:
                    arrays.add(result)  # before the line: an interrupt leaves arrays >= lines, trimmed below
                writer.write(result.to_json())
                done_here = index[0]
                index[0] += 1  # frames written, for the interruption line
                if picture_wanted(done_here):
                    from ..video.pictures import frame_pictures
                    assert pictures is not None
                    written.extend(frame_pictures(model, rig, item, result, pictures, images=item.images))
                result.output = None

            try:
                if workers and pool is not None:
                    stats = pool.run(model, rig, frames, on_result, tracker, progress, args.refine)
                else:
                    stats = run_inference(model, rig, frames, on_result, track=not args.no_track, progress=progress,
                                          tracker_config=tracking, tracker=tracker, refine=args.refine,
                                          keep_planes=pictures is not None)
            except KeyboardInterrupt as exc:
                interrupted = exc
        if interrupted is not None and arrays is not None:
            arrays.keep(out_file.temp.read_bytes().count(b"\n") if not out_file.direct else len(arrays.frames))
        if arrays is not None and npz_file is not None:
            arrays.save(npz_file.temp, cfg.num_joints)
    except (OSError, ValueError) as exc:
        stream.close()  # the overlay videos and the recording stay readable up to the failing frame
        out_file.discard()
        if npz_file is not None:
            npz_file.discard()
        kept = "" if out_file.direct else f"; {args.out}{' and ' + args.npz if args.npz else ''} left as they were"
        if isinstance(exc, ValueError):
            raise ValueError(f"{exc} (at frame {len(done) + index[0] + 1}{kept})") from None
        raise ValueError(f"--out/--npz: writing failed after {index[0]} frames: {exc.strerror or exc} "
                         f"({exc.filename or args.out}){kept}") from None
    except BaseException:
        stream.close()
        out_file.discard()
        if npz_file is not None:
            npz_file.discard()
        raise
    finally:
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)
        if progress is not None:
            progress.close()
    out_file.commit()
    if npz_file is not None:
        npz_file.commit()
    for leftover in leftovers:  # a killed run's frames are now in --out
        leftover.unlink(missing_ok=True)
    outputs = f"{args.out}" + (f", {args.npz}" if args.npz else "")
    if interrupted is not None:
        stream.close()
        total = len(done) + index[0]
        print(f"fastervoxelpose infer: interrupted after {index[0]} of {count} frames; {outputs} hold the {total} "
              "frames done (continue with --resume)", file=sys.stderr)
        return EXIT_TERMINATED if isinstance(interrupted, Terminated) else EXIT_INTERRUPTED
    assert stats is not None
    print(stats.text())
    extra = stream.finish()
    print(f"wrote {outputs}" + (f", {len(written)} pictures in {pictures}" if written else ""))
    if extra:
        print("wrote " + ", ".join(str(p) for p in extra))
    return EXIT_OK


def check_resumed(done: list[dict[str, Any]], cfg: Any, out: str) -> None:
    """The frames ``--resume`` keeps were written by this model (skeleton and joint count)."""
    for doc in done:
        for p in doc.get("people", []):
            joints = p.get("joints") if isinstance(p, dict) else None
            if (not isinstance(joints, list) or len(joints) != cfg.num_joints or p.get("skeleton") != cfg.skeleton
                    or "score" not in p or "id" not in p):
                raise ValueError(f"--resume: {out} frame {doc['frame']}: expected people of {cfg.skeleton} with "
                                 f"{cfg.num_joints} joints (this --model), got "
                                 f"{p.get('skeleton') if isinstance(p, dict) else p!r}: resume with the model that "
                                 "wrote it, or write to another --out")


def replay_tracker(done: list[dict[str, Any]], cfg: Any, tracking: Any) -> Any:
    """A :class:`~fastervoxelpose.tracking.tracker.PoseTracker` fed with the frames ``--resume`` keeps, so
    that ids continue; a warning when the replay does not give back the ids in the file (the
    file's joints are rounded to 0.1 mm and its roots are not stored)."""
    from ..tracking.tracker import PoseTracker, model_skeleton

    tracker = PoseTracker(model_skeleton(cfg.skeleton, cfg.num_joints), tracking)
    mismatched = 0
    for doc in done:
        people = doc.get("people", [])
        poses = np.array([p["joints"] for p in people], dtype=np.float64).reshape(len(people), cfg.num_joints, 3)
        scores = np.array([p["score"] for p in people], dtype=np.float64)
        ids = tracker.update(poses, None, scores, frame=doc["frame"])
        mismatched += sum(a != p.get("id") for a, p in zip(ids, people))
    if mismatched:
        log.warning("--resume: replaying the %d frames kept gave %d ids that differ from the file's; ids after the "
                    "resume may not continue the earlier ones", len(done), mismatched)
    return tracker
