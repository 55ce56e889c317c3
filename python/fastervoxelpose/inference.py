"""Streaming inference: 2D evidence per frame in, 3D poses per frame out (JSONL).

Sources of 2D evidence (each yields :class:`FrameInput` one frame at a time, reading files on
demand):

* :func:`openpose_frames` -- OpenPose JSON folders, one sub-folder per camera (matched to the rig
  by camera name, else in natural order), one file per frame; frame numbers by
  :func:`fastervoxelpose.keypoints.frame_numbers` (the number in the file names that changes from
  file to file: ``cam01.0080.json`` -> 80).
* :func:`coco_frames` -- a COCO keypoint file whose ``images`` carry the camera and the frame
  (``"camera"``/``"frame"`` fields, or a ``file_name`` like ``<camera>/<frame>.jpg``, numbered per
  camera as OpenPose files are).
* :func:`voxelpose_frames` -- the VoxelPose / mmpose 2D prediction pickle (``"{cam}_{frame}"``).
* :func:`npz_frames` -- precomputed heatmaps: an ``.npz`` with ``heatmaps`` ``(F, V, J, H, W)``
  and the heatmap geometry (``image_size`` ``(2,)`` and ``image_to_heatmap`` ``(2, 3)``),
  optionally ``frames`` ``(F,)``.

Keypoints are rendered to the model's heatmaps (:func:`fastervoxelpose.keypoints.heatmaps_from_keypoints`)
in the model's skeleton. :func:`run_inference` runs the model frame by frame and hands each
:class:`FrameResult` to a :class:`JsonlWriter`, which writes one whole line per frame and flushes it
(a crash leaves every finished frame on disk, never half a line)::

    {"frame": 300, "people": [{"id": 0, "score": 0.93, "skeleton": "coco17", "joints": [[x, y, z], ...]}]}

in world millimetres. ``id`` is a track id from :class:`fastervoxelpose.tracking.PoseTracker`
(:data:`STREAM_TRACKING`; ``null`` while a track is tentative, its first ``min_hits - 1`` frames,
and with ``track=False``).
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import os
import re
import time
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence  # noqa: F401

import numpy as np
import torch

from .cameras import CameraRig
from .geometry import HeatmapGeometry
from .keypoints import (OpenPoseFolders, check_keypoint_skeleton, frame_numbers,
                        heatmaps_from_keypoints, read_coco_keypoints, read_voxelpose_predictions)
from .models import FasterVoxelPose
from .onnx_backend import OnnxModel
from .refine import Evidence, RefineConfig, Refiner, check_mode, frame_evidence
from .skeletons import get_skeleton
from .space import Space
from .tracking import PoseTracker, TrackerConfig, model_skeleton

__all__ = ["FrameInput", "Person", "FrameResult", "InferenceStats", "JsonlWriter", "RootTracker",
           "InferenceModel", "checkpoint_path", "load_model", "ONNX_FILES", "onnx_providers", "load_onnx_model",
           "adapt_model", "match_folders", "openpose_frames", "coco_frames", "voxelpose_frames",
           "npz_frames", "image_frames", "output_array", "frame_evidence_of", "frame_people", "run_inference",
           "read_jsonl"]

log = logging.getLogger(__name__)

#: The tracker settings of inference and :class:`~fastervoxelpose.pipeline.Pipeline`: the tracker's
#: defaults (``min_hits=3``: one-off false positives take no ids, a track's first two frames have
#: ``null`` ids; ``min_hits=1`` gives ids at once but more id switches, docs/TRACKING.md).
STREAM_TRACKING = TrackerConfig()

#: What :func:`run_inference` and the sources take: the torch model, or the exported networks in
#: onnxruntime (:class:`~fastervoxelpose.onnx_backend.OnnxModel`); the sources use only ``config``.
InferenceModel = FasterVoxelPose | OnnxModel

#: Source skeleton names accepted for keypoints (OpenPose / COCO).
KEYPOINT_SKELETONS = ("body25", "body25b", "coco17", "halpe26", "wholebody23")


@dataclass
class FrameInput:
    """One frame of evidence: ``heatmaps`` ``(V, H, W, J)`` float32 (channel-last) in the model's
    skeleton, and, for keypoint sources, the per-view detections ``(P_v, J_src, 3)`` (pictures)."""

    frame: int
    heatmaps: np.ndarray
    detections: list[np.ndarray] | None = None
    source_skeleton: str | None = None
    images: list[np.ndarray] | None = None


@dataclass
class Person:
    id: int | None
    score: float
    skeleton: str
    joints: np.ndarray  # (J, 3) world mm
    #: (J, 2) per joint the views it was re-triangulated from (0: the network's joint) and the RMS
    #: reprojection error over them in pixels (NaN for 0 views); None without refinement
    confidence: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"id": self.id, "score": round(float(self.score), 4), "skeleton": self.skeleton,
                               "joints": [[round(float(v), 1) for v in j] for j in self.joints]}
        if self.confidence is not None:
            doc["confidence"] = [[int(n), round(float(r), 2) if np.isfinite(r) else None] for n, r in self.confidence]
        return doc


@dataclass
class FrameResult:
    frame: int
    people: list[Person]
    output: Any = None  # the PoseOutput / OnnxOutput (batch of one) for pictures; None once consumed

    def to_json(self) -> dict[str, Any]:
        return {"frame": int(self.frame), "people": [p.to_json() for p in self.people]}


@dataclass
class InferenceStats:
    frames: int = 0
    people: int = 0
    input_s: float = 0.0   # reading files and rendering heatmaps
    model_s: float = 0.0   # the model's forward
    total_s: float = 0.0

    @property
    def fps(self) -> float:
        return self.frames / self.total_s if self.total_s > 0 else float("nan")

    def text(self) -> str:
        n = max(self.frames, 1)
        return (f"{self.frames} frames, {self.people} people in {self.total_s:.2f} s: {self.fps:.1f} frames/s "
                f"(input {1e3 * self.input_s / n:.1f} ms/frame, model {1e3 * self.model_s / n:.1f} ms/frame)")


class JsonlWriter:
    """Writes one JSON object per line, unbuffered, each line in one ``write`` call, so a reader
    sees whole lines. A write that fails part-way (disk full, file size limit) cuts the file back
    to its last whole line before the error propagates. A process killed (SIGKILL) inside a write
    of more than a page may leave a torn last line: :func:`read_jsonl` drops it. Use as a context
    manager."""

    def __init__(self, path: str | Path, fsync: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: io.FileIO | None = open(self.path, "wb", buffering=0)
        self._size = 0  # bytes of whole lines written
        self._fsync = fsync

    def write(self, doc: dict[str, Any]) -> None:
        if self._file is None:
            raise ValueError(f"{self.path}: writer is closed")
        line = memoryview((json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8"))
        try:
            while line:
                line = line[self._file.write(line) or 0:]
            if self._fsync:
                os.fsync(self._file.fileno())
        except BaseException:  # OSError (disk full), or Ctrl-C between two partial writes
            try:  # cut back to the last whole line; a device (/dev/full) cannot be truncated
                os.ftruncate(self._file.fileno(), self._size)
                self._file.seek(self._size)
            except OSError:
                pass
            raise  # the write's own error (ENOSPC, EFBIG), never the truncate's
        self._size = self._file.tell()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> "JsonlWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The frames of a poses JSONL file (one dict per line). A last line without its newline that
    is not valid JSON is the torn tail of a writer killed mid-line (the kernel may stop a write at
    a page boundary on SIGKILL): it is dropped with a warning."""
    out = []
    text = Path(path).read_text()
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        try:
            json.loads(lines[-1])
        except json.JSONDecodeError:
            log.warning("%s: dropping the unterminated last line (%d bytes), torn by a crash", path, len(lines[-1]))
            lines.pop()
    for i, line in enumerate(lines):
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}: line {i + 1} is not valid JSON ({exc})") from exc
    return out


class RootTracker:
    """Greedy nearest-root identities across frames: a person keeps the id of the closest root of
    the previous frame within ``radius_mm``; others get new ids. The baseline of
    :mod:`fastervoxelpose.tracking_eval`; inference uses :class:`~fastervoxelpose.tracking.PoseTracker`."""

    def __init__(self, radius_mm: float = 500.0):
        self.radius_mm = radius_mm
        self._last: dict[int, np.ndarray] = {}
        self._next = 0

    def assign(self, roots: np.ndarray) -> list[int]:
        ids: list[int | None] = [None] * len(roots)
        pairs = sorted(((float(np.linalg.norm(r[:2] - prev[:2])), i, pid)
                        for i, r in enumerate(roots) for pid, prev in self._last.items()))
        used: set[int] = set()
        for d, i, pid in pairs:
            if d > self.radius_mm:
                break
            if ids[i] is None and pid not in used:
                ids[i] = pid
                used.add(pid)
        for i in range(len(ids)):
            if ids[i] is None:
                ids[i] = self._next
                self._next += 1
        self._last = {pid: roots[i] for i, pid in enumerate(ids) if pid is not None}
        return [int(i) for i in ids if i is not None]


# --- the model ------------------------------------------------------------------------------------
def checkpoint_path(spec: str) -> tuple[Path, str]:
    """The checkpoint file of ``spec`` (a shipped model name or a checkpoint path) and a
    description of where it came from."""
    from .zoo import MODELS, WEIGHTS_DIR, available_models

    if spec in MODELS:
        if spec not in available_models():
            raise FileNotFoundError(f"--model: the shipped model {spec!r} is not installed "
                                    f"(installed: {available_models() or 'none'}); pass a checkpoint path")
        return WEIGHTS_DIR / f"{spec}.safetensors", f"shipped model {spec!r}"
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"--model: {spec!r} is neither a shipped model name ({sorted(MODELS)}) nor a file")
    return path, f"checkpoint {path}"


def load_model(spec: str, device: str = "cpu") -> tuple[FasterVoxelPose, str]:
    """``spec`` is a shipped model name (``fastervoxelpose.zoo``) or a checkpoint path; returns the
    model in eval mode and a description of where it came from."""
    from .checkpoints import load_checkpoint
    from .zoo import MODELS
    from .zoo import load_model as zoo_load

    path, origin = checkpoint_path(spec)
    if spec in MODELS:
        return zoo_load(spec, device).eval(), origin
    return load_checkpoint(path, map_location=device).eval(), origin


#: The files of a ``fastervoxelpose export onnx`` folder.
ONNX_FILES = ("config.json", "birds_eye.onnx", "height.onnx", "plane.onnx", "weight.onnx")


def onnx_providers(device: str) -> list[Any]:
    """onnxruntime execution providers for a torch-style ``device`` (``cpu``, ``cuda``, ``cuda:N``);
    a ValueError when onnxruntime is not installed or lacks the device's provider."""
    import importlib.util

    if importlib.util.find_spec("onnxruntime") is None:
        raise ValueError("--backend onnx: needs onnxruntime, which is not installed (pip install onnxruntime, "
                         "or pip install 'fastervoxelpose[onnx]'; onnxruntime-gpu for --device cuda)")
    import onnxruntime as ort  # type: ignore[import-untyped]

    if device == "cpu":
        return ["CPUExecutionProvider"]
    m = re.fullmatch(r"cuda(?::(\d+))?", device)
    if m is None:
        raise ValueError(f"--device: with --backend onnx expected cpu, cuda or cuda:N, got {device!r}")
    available = ort.get_available_providers()
    if "CUDAExecutionProvider" not in available:
        raise ValueError(f"--device: {device} with --backend onnx needs onnxruntime's CUDAExecutionProvider "
                         f"(pip install onnxruntime-gpu in place of onnxruntime); this onnxruntime "
                         f"{ort.__version__} has {available}")
    return [("CUDAExecutionProvider", {"device_id": int(m.group(1) or 0)}), "CPUExecutionProvider"]


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def load_onnx_model(folder: str | Path, model: str | None = None, device: str = "cpu",
                    threads: int = 0) -> tuple[OnnxModel, str]:
    """The networks of a ``fastervoxelpose export onnx`` ``folder`` in onnxruntime, on ``device``
    (see :func:`onnx_providers`) with ``threads`` intra-op threads (0: onnxruntime's default).
    With ``model`` (a shipped name or checkpoint), the export's :class:`ModelConfig` must equal
    that checkpoint's (read from its metadata, no weights loaded). Returns the model and a
    description of where it came from."""
    from .checkpoints import read_checkpoint_metadata
    from .config import ModelConfig

    providers = onnx_providers(device)  # first: onnxruntime installed, the device usable
    import onnxruntime as ort

    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"--onnx: expected a folder written by 'fastervoxelpose export onnx', got {str(root)!r}, "
                         f"which {'is not a folder' if root.exists() else 'does not exist'}")
    missing = [name for name in ONNX_FILES if not (root / name).is_file()]
    if missing:
        raise ValueError(f"--onnx: {root} is not a 'fastervoxelpose export onnx' folder: expected {list(ONNX_FILES)}, "
                         f"it lacks {missing} (write one with: fastervoxelpose export onnx --model NAME --out DIR)")
    try:
        exported = ModelConfig.from_dict(json.loads((root / "config.json").read_text()))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"--onnx: {root / 'config.json'} does not describe a model ({type(exc).__name__}: {exc})"
                         ) from exc
    if model is not None:
        path, origin = checkpoint_path(model)
        expected = ModelConfig.from_dict(read_checkpoint_metadata(path)["config"])
        if expected != exported:
            a, b = expected.to_dict(), exported.to_dict()
            keys = sorted((k for k in a if a[k] != b.get(k)), key=lambda k: k not in ("num_joints", "skeleton"))
            diff = ", ".join(f"{k} {_short(a[k])} (--model) vs {_short(b.get(k))} (--onnx)" for k in keys[:4])
            more = f" and {len(keys) - 4} more fields" if len(keys) > 4 else ""
            raise ValueError(f"--onnx: {root} was exported from another model than --model {model!r} ({origin}): "
                             f"{diff}{more}")
    onnx_model = OnnxModel(root, threads=threads, providers=providers)
    return onnx_model, f"ONNX export {root} (onnxruntime {ort.__version__}, {device})"


def rig_geometry(model: InferenceModel, rig: CameraRig) -> HeatmapGeometry:
    """The model's heatmap geometry for ``rig``'s image size: the image letterboxed into the
    model's input (heatmap size x the model's stride), keeping the model's heatmap size."""
    g = model.config.heatmap_geometry
    sizes = set(rig.image_sizes)
    if None in sizes:
        raise ValueError("--rig: every camera needs an image size to place its detections in the heatmaps")
    if len(sizes) != 1:
        raise ValueError(f"--rig: the cameras have different image sizes {sorted(sizes, key=str)}; one size per rig is supported")
    size = sizes.pop()
    assert size is not None
    if tuple(size) == tuple(g.image_size):
        return g
    stride = 4  # the backbone stride of every reference config: input = 4 x heatmap
    w, h = g.heatmap_size
    return HeatmapGeometry.letterbox(size, (w * stride, h * stride), (w, h))


def adapt_model(model: InferenceModel, geometry: HeatmapGeometry | None = None, space: Space | None = None,
                min_score: float | None = None) -> InferenceModel:
    """Points the model (torch or :class:`OnnxModel`) at another heatmap geometry / capture space
    / score threshold (the networks are fully convolutional; voxel counts must stay divisible by 4)."""
    changes: dict[str, Any] = {}
    if geometry is not None:
        if tuple(geometry.heatmap_size) != tuple(model.config.heatmap_geometry.heatmap_size):
            raise ValueError(f"heatmap geometry: the model expects heatmaps {model.config.heatmap_geometry.heatmap_size}"
                             f" (W, H), got {geometry.heatmap_size}")
        changes["heatmap_geometry"] = geometry
    if space is not None:
        changes["space"] = space
    if min_score is not None:
        changes["min_score"] = float(min_score)
    if isinstance(model, OnnxModel):
        model.adapt(space=space, geometry=geometry, min_score=min_score)
    elif changes:
        model.config = dataclasses.replace(model.config, **changes)
        model._builders.clear()  # cached sampling tables belong to the old geometry/space
    return model


# --- sources ---------------------------------------------------------------------------------------
def _norm(name: str) -> str:
    name = re.sub(r"(_?json|_?keypoints)$", "", name.lower())
    name = re.sub(r"[^a-z0-9]", "", name)
    return re.sub(r"(?<=[a-z])0+(?=\d)", "", name)  # cam01 ~ cam_1 ~ cam1


def natural_key(name: str) -> list[Any]:
    """Sort key that orders numbers by value: ``view2`` before ``view10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def match_folders(root: str | Path, rig: CameraRig) -> list[Path]:
    """The per-camera sub-folders of ``root`` in rig order: matched by camera name (case, ``_``,
    a ``_json`` suffix and leading zeros ignored). When no folder is named after a camera and
    there are exactly as many folders as cameras, they are taken in natural order (``view2``
    before ``view10``), with a warning that lists the pairing.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
        ValueError: no sub-folders; some folders named after cameras and others not (a typo would
            otherwise swap cameras silently); or names that match no camera and a count that
            differs from the rig's.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"--keypoints: {root} is not a folder")
    subs = sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: natural_key(p.name))
    if not subs:
        raise ValueError(f"--keypoints: {root} holds no per-camera sub-folders")
    by_name: dict[str, Path] = {}
    for p in subs:
        if _norm(p.name) in by_name:
            raise ValueError(f"--keypoints: {root}: sub-folders {by_name[_norm(p.name)].name!r} and {p.name!r} name "
                             "the same camera")
        by_name[_norm(p.name)] = p
    names = rig.names
    matched = [n for n in names if n and _norm(n) in by_name]
    if len(matched) == len(names):
        return [by_name[_norm(n)] for n in names]
    if matched:
        unmatched = [n for n in names if n not in matched]
        spare = [p.name for p in subs if p not in {by_name[_norm(n)] for n in matched}]
        raise ValueError(f"--keypoints: {root}: cameras {unmatched} have no sub-folder named after them "
                         f"(sub-folders left: {spare}); {len(matched)} of {len(names)} cameras match by name, so "
                         "rig order cannot be assumed: rename the folders after the cameras")
    if len(subs) == len(rig):
        log.warning("--keypoints: the folders %s are named after no camera %s: pairing them in natural order (%s); "
                    "name the folders after the cameras to be sure", [p.name for p in subs], names,
                    ", ".join(f"{p.name}->{n or i}" for i, (p, n) in enumerate(zip(subs, names))))
        return subs
    raise ValueError(f"--keypoints: {root} has {len(subs)} sub-folders {[p.name for p in subs]} for {len(rig)} "
                     f"cameras {names}: name them after the cameras or give one per camera")


def _select(frames: Sequence[int], first: int | None, last: int | None, limit: int | None) -> list[int]:
    out = [f for f in frames if (first is None or f >= first) and (last is None or f <= last)]
    return out[:limit] if limit is not None else out


def _render(model: InferenceModel, views: list[np.ndarray], geometry: HeatmapGeometry, source: str,
            sigma: float, min_score: float) -> np.ndarray:
    return heatmaps_from_keypoints(views, [geometry] * len(views), source, model.config.skeleton,
                                   sigma=sigma, min_score=min_score).astype(np.float32, copy=False)


#: Frames read before inference to check that the keypoints are in the ``--skeleton`` given.
SKELETON_CHECK_FRAMES = 5


def openpose_frames(root: str | Path, rig: CameraRig, model: InferenceModel, skeleton: str = "body25",
                    geometry: HeatmapGeometry | None = None, sigma: float = 3.0, min_score: float = 0.1,
                    first: int | None = None, last: int | None = None, limit: int | None = None,
                    frame_pattern: str | None = None) -> tuple[int, Iterator[FrameInput]]:
    """(frame count, iterator of frames) from OpenPose JSON folders under ``root``; frame numbers
    by :func:`fastervoxelpose.keypoints.frame_numbers` (``frame_pattern`` overrides the rule). The
    first :data:`SKELETON_CHECK_FRAMES` frames are read at once to check that the detections are
    in ``skeleton`` (:func:`~fastervoxelpose.keypoints.check_keypoint_skeleton`: BODY_25 and
    BODY_25B have the same joint count)."""
    sk = get_skeleton(skeleton)
    folders = OpenPoseFolders.open(match_folders(root, rig), joints=sk.num_joints, frame_pattern=frame_pattern)
    frames = _select(folders.frames, first, last, limit)
    geo = geometry or model.config.heatmap_geometry
    sample = [people for f in frames[:SKELETON_CHECK_FRAMES] for people in folders.read(f)]
    check_keypoint_skeleton(sample, sk.name, KEYPOINT_SKELETONS)
    check_keypoints_in_images(sample, rig, where="--keypoints")

    def gen() -> Iterator[FrameInput]:
        for f in frames:
            views = folders.read(f)
            yield FrameInput(f, _render(model, views, geo, sk.name, sigma, min_score), views, sk.name)
    return len(frames), gen()


def check_keypoints_in_images(people: Sequence[np.ndarray], rig: CameraRig, where: str) -> None:
    """Warns when detected joints fall outside the rig's image size: the ``--image-size`` or
    the rig's image size is wrong (or width and height are swapped). ``people`` is a list of
    ``(P, J, 3)`` arrays cycling over the rig's views (frame 0 views 0..V-1, frame 1 ...)."""
    outside, total, worst = 0, 0, (0.0, 0.0)
    for i, p in enumerate(people):
        size = rig[i % len(rig)].image_size
        if size is None or not len(p):
            continue
        xy = p[..., :2][p[..., 2] > 0]
        total += len(xy)
        bad = (xy[:, 0] > 1.02 * size[0]) | (xy[:, 1] > 1.02 * size[1]) | (xy < -0.02 * np.array(size)).any(1)
        outside += int(bad.sum())
        if bad.any():
            worst = (max(worst[0], float(xy[:, 0].max())), max(worst[1], float(xy[:, 1].max())))
    if total and outside > 0.05 * total:
        log.warning("%s: %d of %d detected joints lie outside the rig's images %s (up to x = %.0f, y = %.0f): is "
                    "the image size right (width and height swapped, --image-size)?", where, outside, total,
                    rig.image_sizes[0], *worst)


def _coco_camera_frame(image: dict[str, Any], names: list[str], path: Path) -> tuple[int, int | None] | None:
    """(camera index, frame number) of a COCO image; the frame is None when it must come from
    the ``file_name`` (numbered per camera by :func:`~fastervoxelpose.keypoints.frame_numbers`)."""
    cam: Any = image.get("camera", image.get("cam"))
    frame: Any = image.get("frame", image.get("frame_id"))
    fname = str(image.get("file_name", ""))
    if cam is None and fname:
        parts = Path(fname).parts
        cam = parts[-2] if len(parts) >= 2 else None
    if cam is None or (frame is None and not fname):
        return None
    if isinstance(cam, str) and cam in names:
        index = names.index(cam)
    elif isinstance(cam, str) and _norm(cam) in [_norm(n) for n in names]:
        index = [_norm(n) for n in names].index(_norm(cam))
    else:
        try:
            index = int(cam)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: image {image.get('id')!r}: camera {cam!r} is not a rig camera {names}") from None
    if not 0 <= index < len(names):
        raise ValueError(f"{path}: image {image.get('id')!r}: camera index {index} outside the rig's {len(names)}")
    return index, None if frame is None else int(frame)


def coco_frames(path: str | Path, rig: CameraRig, model: InferenceModel, skeleton: str = "coco17",
                geometry: HeatmapGeometry | None = None, sigma: float = 3.0, min_score: float = 0.1,
                first: int | None = None, last: int | None = None, limit: int | None = None,
                frame_pattern: str | None = None) -> tuple[int, Iterator[FrameInput]]:
    """Frames from a COCO keypoint file with ``images`` naming camera and frame (see module doc).
    Frames from file names follow :func:`~fastervoxelpose.keypoints.frame_numbers` per camera
    (``frame_pattern`` overrides the rule); two images of one camera and frame are an error."""
    path = Path(path)
    by_id = read_coco_keypoints(path)  # names the file for any malformed content
    doc = json.loads(path.read_text())
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list):
        raise ValueError(f"{path}: --coco needs a COCO file with 'images' (each naming its camera and frame)")
    sk = get_skeleton(skeleton)
    placed: list[tuple[dict[str, Any], int, int | None]] = []
    for image in doc["images"]:
        cf = _coco_camera_frame(image, rig.names, path) if isinstance(image, dict) else None
        if cf is None:
            raise ValueError(f"{path}: image {image.get('id') if isinstance(image, dict) else image!r} names no "
                             "camera/frame ('camera' and 'frame' fields, or file_name '<camera>/<frame>.jpg')")
        placed.append((image, cf[0], cf[1]))
    numbered: dict[tuple[int, str], int] = {}
    for cam in sorted({c for _, c, f in placed if f is None}):
        names = [str(im["file_name"]) for im, c, f in placed if c == cam and f is None]
        numbered.update({(cam, str(p)): n for n, p in frame_numbers(names, frame_pattern).items()})
    table: dict[int, dict[int, np.ndarray]] = {}
    seen: dict[tuple[int, int], Any] = {}
    for image, cam, frame in placed:
        number = frame if frame is not None else numbered[(cam, str(Path(str(image["file_name"]))))]
        if (cam, number) in seen:
            raise ValueError(f"{path}: images {seen[(cam, number)]!r} and {image.get('id')!r} are both camera "
                             f"{rig.names[cam] or cam} frame {number}")
        seen[(cam, number)] = image.get("id")
        table.setdefault(number, {})[cam] = by_id.get(image["id"], np.zeros((0, sk.num_joints, 3)))
    return _table_frames(table, rig, model, sk.name, geometry, sigma, min_score, first, last, limit)


def voxelpose_frames(path: str | Path, rig: CameraRig, model: InferenceModel, geometry: HeatmapGeometry | None = None,
                     sigma: float = 3.0, min_score: float = 0.0, first: int | None = None, last: int | None = None,
                     limit: int | None = None) -> tuple[int, Iterator[FrameInput]]:
    """Frames from a VoxelPose / mmpose 2D prediction pickle (COCO-17, camera = rig index)."""
    table: dict[int, dict[int, np.ndarray]] = {}
    for (cam, frame), people in read_voxelpose_predictions(path).items():
        if not 0 <= cam < len(rig):
            raise ValueError(f"{path}: camera {cam} outside the rig's {len(rig)} cameras")
        table.setdefault(frame, {})[cam] = people
    return _table_frames(table, rig, model, "coco17", geometry, sigma, min_score, first, last, limit)


def _table_frames(table: dict[int, dict[int, np.ndarray]], rig: CameraRig, model: InferenceModel, source: str,
                  geometry: HeatmapGeometry | None, sigma: float, min_score: float, first: int | None,
                  last: int | None, limit: int | None) -> tuple[int, Iterator[FrameInput]]:
    J = get_skeleton(source).num_joints
    frames = _select(sorted(table), first, last, limit)
    geo = geometry or model.config.heatmap_geometry
    check_keypoints_in_images([table[f].get(v, np.zeros((0, J, 3))) for f in frames[:SKELETON_CHECK_FRAMES]
                               for v in range(len(rig))], rig, where="2D detections")

    def gen() -> Iterator[FrameInput]:
        for f in frames:
            views = [table[f].get(v, np.zeros((0, J, 3))) for v in range(len(rig))]
            yield FrameInput(f, _render(model, views, geo, source, sigma, min_score), views, source)
    return len(frames), gen()


def npz_frames(path: str | Path, rig: CameraRig, model: InferenceModel, first: int | None = None,
               last: int | None = None, limit: int | None = None
               ) -> tuple[int, HeatmapGeometry, Iterator[FrameInput]]:
    """(frame count, heatmap geometry, frames) from a heatmaps ``.npz`` (see module doc).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not an npz (empty, truncated, an ``.npy``), missing or mis-shaped arrays,
            non-finite heatmaps, values far outside [0, 1] (0-255 images), repeated frame numbers.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--heatmaps: {path} {'is not a file' if path.exists() else 'does not exist'}")
    expected = "an .npz with heatmaps (F, V, J, H, W), image_size (2,) and image_to_heatmap (2, 3)"
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"--heatmaps: {path}: expected {expected}; it is not readable as one "
                         f"({type(exc).__name__}: {exc})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"--heatmaps: {path}: expected {expected}, got a single array {getattr(z, 'shape', '')} "
                         "(an .npy file): save the arrays with np.savez")
    with z:
        for key in ("heatmaps", "image_size", "image_to_heatmap"):
            if key not in z:
                raise ValueError(f"--heatmaps: {path}: lacks array {key!r} (needs heatmaps (F, V, J, H, W), "
                                 "image_size (2,), image_to_heatmap (2, 3))")
        try:
            heatmaps = z["heatmaps"]
            size_array = np.asarray(z["image_size"]).ravel()
            affine = np.asarray(z["image_to_heatmap"], dtype=np.float64)
            numbers = z["frames"].astype(int).tolist() if "frames" in z else list(range(len(heatmaps)))
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as exc:
            raise ValueError(f"--heatmaps: {path}: truncated or corrupt npz ({type(exc).__name__}: {exc})") from None
    J, V = model.config.num_joints, len(rig)
    if heatmaps.ndim != 5 or heatmaps.shape[1] != V or heatmaps.shape[2] != J:
        raise ValueError(f"--heatmaps: {path}: heatmaps: expected (F, V={V}, J={J}, H, W), got {heatmaps.shape}")
    if not np.issubdtype(heatmaps.dtype, np.floating):
        raise ValueError(f"--heatmaps: {path}: heatmaps: expected floats in [0, 1], got {heatmaps.dtype}")
    if size_array.shape != (2,) or affine.shape != (2, 3):
        raise ValueError(f"--heatmaps: {path}: expected image_size (2,) and image_to_heatmap (2, 3), got "
                         f"{size_array.shape} and {affine.shape}")
    if len(numbers) != len(heatmaps):
        raise ValueError(f"--heatmaps: {path}: frames: expected {len(heatmaps)} numbers, got {len(numbers)}")
    if len(set(numbers)) != len(numbers):
        raise ValueError(f"--heatmaps: {path}: frames: frame numbers repeat ({len(numbers) - len(set(numbers))} "
                         "duplicates)")
    check_heatmap_values(heatmaps, f"--heatmaps: {path}")
    image_size = (int(size_array[0]), int(size_array[1]))
    H, W = heatmaps.shape[3:]
    geometry = HeatmapGeometry(image_size, (W, H), affine)
    index = {f: i for i, f in enumerate(numbers)}
    frames = _select(numbers, first, last, limit)

    def gen() -> Iterator[FrameInput]:
        for f in frames:
            hm = np.ascontiguousarray(heatmaps[index[f]].transpose(0, 2, 3, 1), dtype=np.float32)
            yield FrameInput(f, hm)
    return len(frames), geometry, gen()


def check_heatmap_values(heatmaps: np.ndarray, where: str) -> None:
    """Heatmaps must be finite and in [0, 1] (the model's training range; the core clamps to it).
    Values above 2 are an error (0-255 images), small excursions (a network's output) a warning.

    Raises:
        ValueError: a NaN or inf value, or values far outside [0, 1].
    """
    if not heatmaps.size:
        return
    finite = np.isfinite(heatmaps)
    if not finite.all():
        frame = int(np.argwhere(~finite)[0][0])
        raise ValueError(f"{where}: heatmaps: {int((~finite).sum())} values are NaN or inf (first in frame index "
                         f"{frame})")
    lo, hi = float(heatmaps.min()), float(heatmaps.max())
    if hi > 2.0 or lo < -1.0:
        hint = " (8-bit images? divide by 255)" if hi > 2.0 else ""
        raise ValueError(f"{where}: heatmaps: expected values in [0, 1], got [{lo:g}, {hi:g}]{hint}")
    if hi > 1.0 or lo < 0.0:
        outside = int(((heatmaps > 1.0) | (heatmaps < 0.0)).sum())
        log.warning("%s: heatmaps: %d values lie outside [0, 1] (range [%g, %g]) and are clamped to it", where,
                    outside, lo, hi)


IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def image_frames(root: str | Path, rig: CameraRig, model: InferenceModel, backbone: Any,
                 first: int | None = None, last: int | None = None, limit: int | None = None,
                 frame_pattern: str | None = None) -> tuple[int, HeatmapGeometry, Iterator[FrameInput]]:
    """(frame count, heatmap geometry, frames) from images: one sub-folder per camera (matched as
    :func:`match_folders`), frames matched by :func:`~fastervoxelpose.keypoints.frame_numbers`, turned into
    heatmaps by ``backbone`` (a :class:`fastervoxelpose.backbone.PoseResNet` with the model's
    joints) at input = 4 x the model's heatmap size. Frames keep their images (``FrameInput.images``)."""
    import cv2

    folders = match_folders(root, rig)
    files = []
    for folder in folders:
        names = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        if not names:
            raise ValueError(f"--images: {folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        files.append(frame_numbers(names, frame_pattern))
    common = sorted(set(files[0]).intersection(*files[1:]))
    frames = _select(common, first, last, limit)
    if getattr(backbone, "num_joints", None) != model.config.num_joints:
        raise ValueError(f"--backbone: it has {getattr(backbone, 'num_joints', None)} joints, the model "
                         f"{model.config.num_joints}")
    w, h = model.config.heatmap_geometry.heatmap_size
    geometry = rig_geometry(model, rig)

    def gen() -> Iterator[FrameInput]:
        for f in frames:
            images = []
            for by_frame in files:
                im = cv2.imread(str(by_frame[f]), cv2.IMREAD_COLOR)
                if im is None:
                    raise ValueError(f"--images: {by_frame[f]} is not a readable image")
                images.append(cv2.cvtColor(im, cv2.COLOR_BGR2RGB))
            heatmaps, _ = backbone.images_to_heatmaps(images, input_size=(4 * w, 4 * h))
            item = FrameInput(f, np.ascontiguousarray(heatmaps.transpose(0, 2, 3, 1), dtype=np.float32))
            item.images = images
            yield item
    return len(frames), geometry, gen()


# --- the loop ------------------------------------------------------------------------------------
def output_array(x: Any) -> np.ndarray:
    """A field of a model output as numpy: a torch tensor (any device; half precision as float32)
    of :class:`~fastervoxelpose.models.PoseOutput`, or an array of :class:`~fastervoxelpose.onnx_backend.OnnxOutput`."""
    if isinstance(x, np.ndarray):
        return x
    t = x.detach().cpu()
    return (t.float() if t.is_floating_point() else t).numpy()


def frame_evidence_of(model: InferenceModel, item: Any) -> Evidence | None:
    """The 2D evidence of a frame for the refinement: a :class:`FrameInput`'s detections (keypoint
    sources), else its heatmaps (or ``item`` itself: heatmaps ``(V, H, W, J)`` or ``(V, J, H, W)``)
    in the model's heatmap geometry; None for anything else."""
    detections, source = (item.detections, item.source_skeleton) if isinstance(item, FrameInput) else (None, None)
    heatmaps = item.heatmaps if isinstance(item, FrameInput) else item
    J = model.config.num_joints
    if isinstance(heatmaps, torch.Tensor):
        heatmaps = heatmaps.detach().cpu().numpy()
    if isinstance(heatmaps, np.ndarray) and heatmaps.ndim == 4 and J in (heatmaps.shape[1], heatmaps.shape[-1]):
        heatmaps = heatmaps if heatmaps.shape[-1] == J else np.moveaxis(heatmaps, 1, -1)
    else:
        heatmaps = None
    return frame_evidence(model.config.skeleton, model.config.heatmap_geometry, heatmaps, detections, source)


def frame_people(model: InferenceModel, out: Any, tracker: PoseTracker | RootTracker | None,
                 frame: int | None = None, refiner: Refiner | None = None, evidence: Evidence | None = None,
                 refine: str = "full") -> list[Person]:
    """The valid people of a batch-of-one output, best first, with the tracker's ids; with a
    ``refiner`` and the frame's ``evidence``, verified and refined first (``refine``: ``"full"``,
    ``"verify"`` or ``"none"``, :mod:`fastervoxelpose.refine`)."""
    valid = output_array(out.valid[0])
    scores = output_array(out.scores[0])
    poses = output_array(out.poses[0])
    roots = output_array(out.roots[0])
    keep = [k for k in np.argsort(-scores) if valid[k]]
    confidence: list[np.ndarray | None] = [None] * len(keep)
    if refiner is not None and evidence is not None and refine != "none" and keep:
        result = refiner(poses[keep], scores[keep], evidence, refine)
        by_score = sorted(range(len(result)), key=lambda i: -float(result.scores[i]))  # people sorted by score
        keep = [keep[int(result.index[i])] for i in by_score]
        poses = poses.copy()
        poses[keep] = result.poses[by_score]
        confidence = [np.stack([result.views[i], result.residual_px[i]], axis=1) if result.refined else None
                      for i in by_score]
    ids: list[int | None]
    if isinstance(tracker, PoseTracker):
        ids = tracker.update(poses[keep].reshape(len(keep), poses.shape[-2], 3),
                             roots[keep].reshape(len(keep), 3), scores[keep], frame=frame)
    elif tracker is not None:
        ids = list(tracker.assign(roots[keep]))
    else:
        ids = [None] * len(keep)
    return [Person(ids[i], float(scores[k]), model.config.skeleton, poses[k], confidence[i])
            for i, k in enumerate(keep)]


def run_inference(model: InferenceModel, rig: CameraRig, frames: Iterable[FrameInput],
                  on_result: Callable[[FrameResult, FrameInput], None] | None = None,
                  track: bool = True, progress: Any = None,
                  tracker_config: TrackerConfig | None = None, tracker: PoseTracker | None = None,
                  refine: str = "full", refine_config: RefineConfig | None = None) -> InferenceStats:
    """Runs ``model`` (torch, or the ONNX networks in an :class:`OnnxModel`) on each frame as it
    arrives and calls ``on_result(result, frame_input)`` (which may keep ``result.output``, the
    :class:`PoseOutput` or :class:`OnnxOutput`, for pictures). The poses are verified and refined
    with each frame's 2D evidence (``refine``: ``"full"``, ``"verify"``, or ``"none"`` for the
    network's poses alone; ``refine_config``, :mod:`fastervoxelpose.refine`). ``track`` gives ids
    with a :class:`~fastervoxelpose.tracking.PoseTracker` (``tracker_config``, default
    :data:`STREAM_TRACKING`), or ``tracker`` when given (e.g. one that has seen earlier frames);
    frame numbers must then increase. Returns the timing statistics."""
    check_mode(refine)
    refiner = Refiner(rig, model.config.skeleton, refine_config) if refine != "none" else None
    stats = InferenceStats()
    if track and tracker is None:
        tracker = PoseTracker(model_skeleton(model.config.skeleton, model.config.num_joints),
                              tracker_config or STREAM_TRACKING)
    elif not track:
        tracker = None
    start = time.perf_counter()
    it = iter(frames)
    if isinstance(model, FasterVoxelPose):
        model.eval()
    while True:
        t0 = time.perf_counter()
        try:
            item = next(it)
        except StopIteration:
            break
        t1 = time.perf_counter()
        with torch.no_grad():
            out = model(item.heatmaps[None], rig)
        t2 = time.perf_counter()
        stats.input_s += t1 - t0
        stats.model_s += t2 - t1
        evidence = frame_evidence_of(model, item) if refiner is not None else None
        people = frame_people(model, out, tracker, item.frame, refiner, evidence, refine)
        result = FrameResult(item.frame, people, out)
        stats.frames += 1
        stats.people += len(result.people)
        if on_result is not None:
            on_result(result, item)
        if progress is not None:
            progress.update(1)
    stats.total_s = time.perf_counter() - start
    return stats


@dataclass
class PoseArrays:
    """Collects results for the optional ``.npz``: poses ``(F, K, J, 3)`` (NaN padding), scores,
    ids (-1 padding), frame numbers and the per-joint confidence of the refinement,
    ``confidence_views`` ``(F, K, J)`` (0: the network's joint) and ``confidence_residual_px``
    (NaN where not re-triangulated)."""

    frames: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    scores: list[np.ndarray] = field(default_factory=list)
    ids: list[np.ndarray] = field(default_factory=list)
    confidence: list[np.ndarray] = field(default_factory=list)

    def add(self, result: FrameResult) -> None:
        self.frames.append(result.frame)
        self.poses.append(np.stack([p.joints for p in result.people]) if result.people else np.zeros((0, 0, 3)))
        self.scores.append(np.array([p.score for p in result.people]))
        self.ids.append(np.array([-1 if p.id is None else p.id for p in result.people]))
        J = len(result.people[0].joints) if result.people else 0
        self.confidence.append(np.stack([p.confidence if p.confidence is not None else np.full((J, 2), np.nan)
                                         for p in result.people]) if result.people else np.zeros((0, 0, 2)))

    def add_json(self, doc: dict[str, Any]) -> None:
        """Adds a frame read back from a poses JSONL line (``--resume``)."""
        people = doc["people"]
        self.frames.append(int(doc["frame"]))
        self.poses.append(np.array([p["joints"] for p in people], dtype=np.float64) if people
                          else np.zeros((0, 0, 3)))
        self.scores.append(np.array([p["score"] for p in people], dtype=np.float64))
        self.ids.append(np.array([-1 if p["id"] is None else p["id"] for p in people], dtype=np.int64))
        J = len(people[0]["joints"]) if people else 0
        self.confidence.append(np.array([p["confidence"] if p.get("confidence") is not None else np.full((J, 2), np.nan)
                                         for p in people], dtype=np.float64) if people else np.zeros((0, 0, 2)))

    def keep(self, count: int) -> None:
        """Keeps the first ``count`` frames (those a file written alongside holds)."""
        for name in ("frames", "poses", "scores", "ids", "confidence"):
            del getattr(self, name)[count:]

    def save(self, path: str | Path, num_joints: int) -> None:
        """Writes the ``.npz`` to exactly ``path`` (no ``.npz`` suffix added)."""
        K = max([len(s) for s in self.scores] + [1])
        F = len(self.frames)
        poses = np.full((F, K, num_joints, 3), np.nan, dtype=np.float32)
        scores = np.full((F, K), np.nan, dtype=np.float32)
        ids = np.full((F, K), -1, dtype=np.int64)
        views = np.zeros((F, K, num_joints), dtype=np.int64)
        residual = np.full((F, K, num_joints), np.nan, dtype=np.float32)
        for i, (p, s, d, c) in enumerate(zip(self.poses, self.scores, self.ids, self.confidence)):
            if not len(s):
                continue
            poses[i, :len(s)] = p
            scores[i, :len(s)] = s
            ids[i, :len(s)] = d
            views[i, :len(s)] = np.nan_to_num(c[..., 0]).astype(np.int64)
            residual[i, :len(s)] = c[..., 1]
        with open(path, "wb") as f:  # a file object: numpy adds no ".npz" to the name
            np.savez_compressed(f, frames=np.array(self.frames, dtype=np.int64), poses=poses, scores=scores, ids=ids,
                                confidence_views=views, confidence_residual_px=residual)
