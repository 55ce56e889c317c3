"""Sources of 2D evidence for inference: each yields :class:`FrameInput` one frame at a time,
reading files on demand.

* :func:`openpose_frames` -- OpenPose JSON folders, one sub-folder per camera (matched to the rig
  by camera name, else in natural order), one file per frame; frame numbers by
  :func:`fastervoxelpose.io.keypoints.frame_numbers` (the number in the file names that changes
  from file to file: ``cam01.0080.json`` -> 80).
* :func:`coco_frames` -- a COCO keypoint file whose ``images`` carry the camera and the frame
  (``"camera"``/``"frame"`` fields, or a ``file_name`` like ``<camera>/<frame>.jpg``, numbered per
  camera as OpenPose files are).
* :func:`voxelpose_frames` -- the VoxelPose / mmpose 2D prediction pickle (``"{cam}_{frame}"``).
* :func:`npz_frames` -- precomputed heatmaps: an ``.npz`` with ``heatmaps`` ``(F, V, J, H, W)``
  and the heatmap geometry (``image_size`` ``(2,)`` and ``image_to_heatmap`` ``(2, 3)``),
  optionally ``frames`` ``(F,)``.
* :func:`image_frames` -- image folders through a 2D backbone.

Keypoints are rendered to the model's heatmaps (:func:`fastervoxelpose.io.keypoints.heatmaps_from_keypoints`)
in the model's skeleton. A source needs only the model's configuration (``model.config``). With
``defer_rendering`` the keypoint sources yield frames whose heatmaps are rendered later
(:meth:`FrameInput.rendered`), where the frame runs: in a frame worker process, the rendering
is spread over the cores with the networks (:mod:`fastervoxelpose.runtime.frame_workers`).
"""

from __future__ import annotations

import json
import logging
import re
import zipfile
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterator, Protocol, Sequence

import numpy as np

from ..core.cameras import CameraRig
from ..core.config import ModelConfig
from ..core.geometry import HeatmapGeometry
from ..core.skeletons import get_skeleton
from .keypoints import (OpenPoseFolders, check_keypoint_skeleton, frame_numbers, heatmaps_from_keypoints,
                        read_coco_keypoints, read_voxelpose_predictions)


class ModelWithConfig(Protocol):
    """What a source needs of a model (torch or ONNX): its configuration."""

    config: ModelConfig


log = logging.getLogger(__name__)


#: Source skeleton names accepted for keypoints (OpenPose / COCO).
KEYPOINT_SKELETONS = ("body25", "body25b", "coco17", "halpe26", "wholebody23")


@dataclass(frozen=True)
class KeypointRenderer:
    """Renders one frame's per-view detections ``(P_v, J_src, 3)`` in ``source`` skeleton to
    heatmaps ``(V, H, W, J)`` float32 in the model's ``skeleton`` and heatmap ``geometry``
    (:func:`~fastervoxelpose.io.keypoints.heatmaps_from_keypoints`); picklable."""

    geometry: HeatmapGeometry
    source: str
    skeleton: str
    sigma: float
    min_score: float

    def __call__(self, views: list[np.ndarray]) -> np.ndarray:
        return heatmaps_from_keypoints(views, [self.geometry] * len(views), self.source, self.skeleton,
                                       sigma=self.sigma, min_score=self.min_score).astype(np.float32, copy=False)


@dataclass
class FrameInput:
    """One frame of evidence: ``heatmaps`` ``(V, H, W, J)`` float32 (channel-last) in the model's
    skeleton, and, for keypoint sources, the per-view detections ``(P_v, J_src, 3)`` (pictures).
    A frame of a source with ``defer_rendering`` has ``heatmaps`` None and its ``render``:
    :meth:`rendered` gives the frame with them."""

    frame: int
    heatmaps: np.ndarray | None
    detections: list[np.ndarray] | None = None
    source_skeleton: str | None = None
    images: list[np.ndarray] | None = None
    render: KeypointRenderer | None = None

    def rendered(self) -> "FrameInput":
        """This frame with its heatmaps (itself when it has them)."""
        if self.heatmaps is not None or self.render is None or self.detections is None:
            return self
        return replace(self, heatmaps=self.render(self.detections), render=None)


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
        raise FileNotFoundError(f"root: {root} is not a folder")
    subs = sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: natural_key(p.name))
    if not subs:
        raise ValueError(f"root: {root} holds no per-camera sub-folders")
    by_name: dict[str, Path] = {}
    for p in subs:
        if _norm(p.name) in by_name:
            raise ValueError(f"root: {root}: sub-folders {by_name[_norm(p.name)].name!r} and {p.name!r} name "
                             "the same camera")
        by_name[_norm(p.name)] = p
    names = rig.names
    matched = [n for n in names if n and _norm(n) in by_name]
    if len(matched) == len(names):
        return [by_name[_norm(n)] for n in names]
    if matched:
        unmatched = [n for n in names if n not in matched]
        spare = [p.name for p in subs if p not in {by_name[_norm(n)] for n in matched}]
        raise ValueError(f"root: {root}: cameras {unmatched} have no sub-folder named after them "
                         f"(sub-folders left: {spare}); {len(matched)} of {len(names)} cameras match by name, so "
                         "rig order cannot be assumed: rename the folders after the cameras")
    if len(subs) == len(rig):
        log.warning("%s: the folders %s are named after no camera %s: pairing them in natural order (%s); "
                    "name the folders after the cameras to be sure", root, [p.name for p in subs], names,
                    ", ".join(f"{p.name}->{n or i}" for i, (p, n) in enumerate(zip(subs, names))))
        return subs
    raise ValueError(f"root: {root} has {len(subs)} sub-folders {[p.name for p in subs]} for {len(rig)} "
                     f"cameras {names}: name them after the cameras or give one per camera")


def _select(frames: Sequence[int], first: int | None, last: int | None, limit: int | None) -> list[int]:
    out = [f for f in frames if (first is None or f >= first) and (last is None or f <= last)]
    return out[:limit] if limit is not None else out


def _frame(frame: int, views: list[np.ndarray], render: KeypointRenderer, defer: bool) -> FrameInput:
    if defer:
        return FrameInput(frame, None, views, render.source, render=render)
    return FrameInput(frame, render(views), views, render.source)


#: Frames read before inference to check that the keypoints are in the ``--skeleton`` given.
SKELETON_CHECK_FRAMES = 5


def openpose_frames(root: str | Path, rig: CameraRig, model: ModelWithConfig, skeleton: str = "body25",
                    geometry: HeatmapGeometry | None = None, sigma: float = 3.0, min_score: float = 0.1,
                    first: int | None = None, last: int | None = None, limit: int | None = None,
                    frame_pattern: str | None = None, defer_rendering: bool = False) -> tuple[int, Iterator[FrameInput]]:
    """(frame count, iterator of frames) from OpenPose JSON folders under ``root``; frame numbers
    by :func:`fastervoxelpose.io.keypoints.frame_numbers` (``frame_pattern`` overrides the rule). The
    first :data:`SKELETON_CHECK_FRAMES` frames are read at once to check that the detections are
    in ``skeleton`` (:func:`~fastervoxelpose.io.keypoints.check_keypoint_skeleton`: BODY_25 and
    BODY_25B have the same joint count)."""
    sk = get_skeleton(skeleton)
    folders = OpenPoseFolders.open(match_folders(root, rig), joints=sk.num_joints, frame_pattern=frame_pattern)
    frames = _select(folders.frames, first, last, limit)
    geo = geometry or model.config.heatmap_geometry
    sample = [people for f in frames[:SKELETON_CHECK_FRAMES] for people in folders.read(f)]
    check_keypoint_skeleton(sample, sk.name, KEYPOINT_SKELETONS)
    check_keypoints_in_images(sample, rig, where="root")

    render = KeypointRenderer(geo, sk.name, model.config.skeleton, sigma, min_score)

    def gen() -> Iterator[FrameInput]:
        for f in frames:
            yield _frame(f, folders.read(f), render, defer_rendering)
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
    the ``file_name`` (numbered per camera by :func:`~fastervoxelpose.io.keypoints.frame_numbers`)."""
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


def coco_frames(path: str | Path, rig: CameraRig, model: ModelWithConfig, skeleton: str = "coco17",
                geometry: HeatmapGeometry | None = None, sigma: float = 3.0, min_score: float = 0.1,
                first: int | None = None, last: int | None = None, limit: int | None = None,
                frame_pattern: str | None = None, defer_rendering: bool = False) -> tuple[int, Iterator[FrameInput]]:
    """Frames from a COCO keypoint file with ``images`` naming camera and frame (see module doc).
    Frames from file names follow :func:`~fastervoxelpose.io.keypoints.frame_numbers` per camera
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
    return _table_frames(table, rig, model, sk.name, geometry, sigma, min_score, first, last, limit, defer_rendering)


def voxelpose_frames(path: str | Path, rig: CameraRig, model: ModelWithConfig, geometry: HeatmapGeometry | None = None,
                     sigma: float = 3.0, min_score: float = 0.0, first: int | None = None, last: int | None = None,
                     limit: int | None = None, defer_rendering: bool = False) -> tuple[int, Iterator[FrameInput]]:
    """Frames from a VoxelPose / mmpose 2D prediction pickle (COCO-17, camera = rig index)."""
    table: dict[int, dict[int, np.ndarray]] = {}
    for (cam, frame), people in read_voxelpose_predictions(path).items():
        if not 0 <= cam < len(rig):
            raise ValueError(f"{path}: camera {cam} outside the rig's {len(rig)} cameras")
        table.setdefault(frame, {})[cam] = people
    return _table_frames(table, rig, model, "coco17", geometry, sigma, min_score, first, last, limit,
                         defer_rendering)


def _table_frames(table: dict[int, dict[int, np.ndarray]], rig: CameraRig, model: ModelWithConfig, source: str,
                  geometry: HeatmapGeometry | None, sigma: float, min_score: float, first: int | None,
                  last: int | None, limit: int | None, defer_rendering: bool = False
                  ) -> tuple[int, Iterator[FrameInput]]:
    J = get_skeleton(source).num_joints
    frames = _select(sorted(table), first, last, limit)
    geo = geometry or model.config.heatmap_geometry
    check_keypoints_in_images([table[f].get(v, np.zeros((0, J, 3))) for f in frames[:SKELETON_CHECK_FRAMES]
                               for v in range(len(rig))], rig, where="2D detections")

    render = KeypointRenderer(geo, source, model.config.skeleton, sigma, min_score)

    def gen() -> Iterator[FrameInput]:
        for f in frames:
            yield _frame(f, [table[f].get(v, np.zeros((0, J, 3))) for v in range(len(rig))], render, defer_rendering)
    return len(frames), gen()


def npz_frames(path: str | Path, rig: CameraRig, model: ModelWithConfig, first: int | None = None,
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
        raise FileNotFoundError(f"path: {path} {'is not a file' if path.exists() else 'does not exist'}")
    expected = "an .npz with heatmaps (F, V, J, H, W), image_size (2,) and image_to_heatmap (2, 3)"
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"path: {path}: expected {expected}; it is not readable as one "
                         f"({type(exc).__name__}: {exc})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"path: {path}: expected {expected}, got a single array {getattr(z, 'shape', '')} "
                         "(an .npy file): save the arrays with np.savez")
    with z:
        for key in ("heatmaps", "image_size", "image_to_heatmap"):
            if key not in z:
                raise ValueError(f"path: {path}: lacks array {key!r} (needs heatmaps (F, V, J, H, W), "
                                 "image_size (2,), image_to_heatmap (2, 3))")
        try:
            heatmaps = z["heatmaps"]
            size_array = np.asarray(z["image_size"]).ravel()
            affine = np.asarray(z["image_to_heatmap"], dtype=np.float64)
            numbers = z["frames"].astype(int).tolist() if "frames" in z else list(range(len(heatmaps)))
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as exc:
            raise ValueError(f"path: {path}: truncated or corrupt npz ({type(exc).__name__}: {exc})") from None
    J, V = model.config.num_joints, len(rig)
    if heatmaps.ndim != 5 or heatmaps.shape[1] != V or heatmaps.shape[2] != J:
        raise ValueError(f"path: {path}: heatmaps: expected (F, V={V}, J={J}, H, W), got {heatmaps.shape}")
    if not np.issubdtype(heatmaps.dtype, np.floating):
        raise ValueError(f"path: {path}: heatmaps: expected floats in [0, 1], got {heatmaps.dtype}")
    if size_array.shape != (2,) or affine.shape != (2, 3):
        raise ValueError(f"path: {path}: expected image_size (2,) and image_to_heatmap (2, 3), got "
                         f"{size_array.shape} and {affine.shape}")
    if len(numbers) != len(heatmaps):
        raise ValueError(f"path: {path}: frames: expected {len(heatmaps)} numbers, got {len(numbers)}")
    if len(set(numbers)) != len(numbers):
        raise ValueError(f"path: {path}: frames: frame numbers repeat ({len(numbers) - len(set(numbers))} "
                         "duplicates)")
    check_heatmap_values(heatmaps, f"path: {path}")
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


def image_frames(root: str | Path, rig: CameraRig, model: ModelWithConfig, backbone: Any,
                 first: int | None = None, last: int | None = None, limit: int | None = None,
                 frame_pattern: str | None = None) -> tuple[int, HeatmapGeometry, Iterator[FrameInput]]:
    """(frame count, heatmap geometry, frames) from images: one sub-folder per camera (matched as
    :func:`match_folders`), frames matched by :func:`~fastervoxelpose.io.keypoints.frame_numbers`, turned into
    heatmaps by ``backbone`` (a :class:`fastervoxelpose.models.backbone.PoseResNet` with the model's
    joints) at input = 4 x the model's heatmap size. Frames keep their images (``FrameInput.images``)."""
    import cv2

    folders = match_folders(root, rig)
    files = []
    for folder in folders:
        names = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        if not names:
            raise ValueError(f"root: {folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        files.append(frame_numbers(names, frame_pattern))
    common = sorted(set(files[0]).intersection(*files[1:]))
    frames = _select(common, first, last, limit)
    if getattr(backbone, "num_joints", None) != model.config.num_joints:
        raise ValueError(f"backbone: it has {getattr(backbone, 'num_joints', None)} joints, the model "
                         f"{model.config.num_joints}")
    w, h = model.config.heatmap_geometry.heatmap_size
    geometry = model.config.heatmap_geometry.for_rig(rig)

    def gen() -> Iterator[FrameInput]:
        for f in frames:
            images = []
            for by_frame in files:
                im = cv2.imread(str(by_frame[f]), cv2.IMREAD_COLOR)
                if im is None:
                    raise ValueError(f"root: {by_frame[f]} is not a readable image")
                images.append(cv2.cvtColor(im, cv2.COLOR_BGR2RGB))
            heatmaps, _ = backbone.images_to_heatmaps(images, input_size=(4 * w, 4 * h))
            item = FrameInput(f, np.ascontiguousarray(heatmaps.transpose(0, 2, 3, 1), dtype=np.float32))
            item.images = images
            yield item
    return len(frames), geometry, gen()
