"""Readers for 2D keypoint detections, and mapping them to the model's joints.

Every reader returns keypoints as float64 ``(P, J, 3)`` arrays of ``(x, y, score)`` in
original-image pixels; a missing joint has score 0 (OpenPose writes it as ``0, 0, 0``).
:func:`to_model_joints` maps them to the model's skeleton with missing joints as NaN, ready for
:func:`fastervoxelpose.core.heatmap_render.render_heatmaps`; :func:`heatmaps_from_keypoints` does both.

Formats: OpenPose JSON folders (one folder per camera, one file per frame; BODY_25 or BODY_25B),
COCO-style keypoint JSON (ground-truth ``annotations`` or a results list), and the VoxelPose /
Faster VoxelPose prediction pickle (``{"{cam}_{frame}": [{"pred": (17, 2|3)}, ...]}``).
"""

from __future__ import annotations

import json
import logging
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.geometry import HeatmapGeometry
from ..core.heatmap_render import render_heatmaps
from ..core.skeletons import Skeleton, convert, get_skeleton
from ..core.validation import names_the_file

log = logging.getLogger(__name__)


def _keypoint_array(flat: Any, joints: int | None, path: str | Path, where: str) -> np.ndarray:
    try:
        a = np.asarray(flat, dtype=np.float64).ravel()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {where}: expected numbers, got {flat!r:.60}") from exc
    if a.size % 3 or (joints is not None and a.size != 3 * joints):
        raise ValueError(f"{path}: {where}: expected {'3 x J' if joints is None else 3 * joints} values "
                         f"(x, y, score), got {a.size}")
    return a.reshape(-1, 3)


# --- OpenPose ---------------------------------------------------------------------------------
@names_the_file()
def read_openpose_json(path: str | Path, joints: int | None = 25) -> np.ndarray:
    """One OpenPose JSON file -> ``(P, J, 3)`` from ``people[].pose_keypoints_2d``."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(doc, dict) or "people" not in doc:
        raise ValueError(f"{path}: lacks field 'people'")
    people = []
    for i, person in enumerate(doc["people"]):
        if not isinstance(person, dict) or "pose_keypoints_2d" not in person:
            raise ValueError(f"{path}: people[{i}] lacks field 'pose_keypoints_2d'")
        people.append(_keypoint_array(person["pose_keypoints_2d"], joints, path, f"people[{i}].pose_keypoints_2d"))
    J = joints if joints is not None else (people[0].shape[0] if people else 0)
    return np.stack(people) if people else np.zeros((0, J, 3))


_DIGITS = re.compile(r"\d+")
_FRAME_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def frame_number(path: str | Path, pattern: str | None = None) -> int:
    """The frame number of one file name: the group of ``pattern`` (a regular expression with
    one capture group, searched in the name), else the last group of digits in the name
    (``cam02.0080.json`` -> 80). For the files of a folder use :func:`frame_numbers`, which
    finds the group that changes from file to file."""
    name = Path(path).name
    if pattern is not None:
        m = _compile_frame_pattern(pattern).search(name)
        if m is None:
            raise ValueError(f"frame_pattern: {pattern!r} does not match the file name {name!r}")
        return int(m.group(1))
    m = _FRAME_NUMBER.search(name)
    if m is None:
        raise ValueError(f"{path}: no frame number in the file name")
    return int(m.group(1))


def _compile_frame_pattern(pattern: str) -> re.Pattern[str]:
    try:
        rx = re.compile(pattern)
    except re.error as exc:
        raise ValueError(f"frame_pattern: {pattern!r} is not a regular expression ({exc})") from None
    if rx.groups != 1:
        raise ValueError(f"frame_pattern: expected a regular expression with exactly one capture group "
                         f"around the frame number (e.g. 'frame_(\\d+)'), got {pattern!r} with {rx.groups} groups")
    return rx


def frame_numbers(paths: Sequence[str | Path], pattern: str | None = None) -> dict[int, Path]:
    """``{frame number: path}`` for the files of one folder (one camera).

    The rule: the name of each file is split into its groups of digits, counted from the end
    of the name; the frame number is the one group that differs between the files
    (``frame_0003_body25.json`` -> 3: ``25`` is the same in every file; ``cam01.0080.json`` ->
    80). With one file, or when no group differs, it is the last group. ``pattern`` (a regular
    expression with one capture group, searched in each name) overrides the rule.

    Raises:
        ValueError: a name without digits (or not matching ``pattern``), several groups that
            differ (pass ``pattern``), or two files with the same frame number.
    """
    files = [Path(p) for p in sorted(paths, key=str)]
    if pattern is not None:
        numbers = [frame_number(p, pattern) for p in files]
    else:
        groups = [_DIGITS.findall(p.name) for p in files]
        for p, g in zip(files, groups):
            if not g:
                raise ValueError(f"{p}: no frame number in the file name: give the frame pattern (frame_pattern)")
        shared = min(len(g) for g in groups)
        varying = [k for k in range(1, shared + 1) if len({int(g[-k]) for g in groups}) > 1]
        if len(varying) > 1:
            raise ValueError(f"{files[0].parent}: the file names have {len(varying)} numbers that change from file "
                             f"to file ({files[0].name!r}, {files[-1].name!r}): say which one is the frame with "
                             f"the frame pattern (frame_pattern), e.g. '_(\\d+)\\.json$'")
        k = varying[0] if varying else 1
        numbers = [int(g[-k]) for g in groups]
    out: dict[int, Path] = {}
    for n, p in zip(numbers, files):
        if n in out:
            raise ValueError(f"{p.parent}: {out[n].name!r} and {p.name!r} both have frame number {n} "
                             "(say where the frame number is with the frame pattern (frame_pattern))")
        out[n] = p
    return out


@dataclass(frozen=True)
class OpenPoseFolders:
    """Synchronised OpenPose output: one folder per camera, one JSON per frame, matched by frame
    number. ``frames`` are the frame numbers present in every folder; files are read on demand."""

    folders: tuple[Path, ...]
    files: tuple[dict[int, Path], ...]
    frames: tuple[int, ...]
    joints: int = 25

    @classmethod
    def open(cls, folders: Sequence[str | Path], joints: int = 25,
             frame_pattern: str | None = None) -> "OpenPoseFolders":
        """Opens one folder per camera; frame numbers by :func:`frame_numbers` (``frame_pattern``
        overrides the rule)."""
        paths = tuple(Path(f) for f in folders)
        files = []
        for folder in paths:
            if not folder.is_dir():
                raise ValueError(f"{folder}: not a folder of OpenPose JSON files")
            names = sorted(folder.glob("*.json"))
            if not names:
                raise ValueError(f"{folder}: holds no .json files")
            by_frame = frame_numbers(names, frame_pattern)
            files.append(by_frame)
        common = set(files[0]).intersection(*files[1:])
        dropped = set().union(*files) - common
        if dropped:
            log.warning("OpenPose folders: %d frames are missing in some camera and are skipped", len(dropped))
        return cls(paths, tuple(files), tuple(sorted(common)), joints)

    def __len__(self) -> int:
        return len(self.frames)

    def read(self, frame: int) -> list[np.ndarray]:
        """Per camera ``(P_v, J, 3)`` for one frame number."""
        if frame not in self.frames:
            raise KeyError(f"frame {frame} is not in every folder")
        return [read_openpose_json(f[frame], self.joints) for f in self.files]


# --- COCO ---------------------------------------------------------------------------------------
@names_the_file()
def read_coco_keypoints(path: str | Path, by: str = "image_id") -> dict[Any, np.ndarray]:
    """COCO-style keypoints: a ground-truth file (``{"images", "annotations": [{"image_id",
    "keypoints": 3 J values with visibility v in 0/1/2}]}``) or a results list (``[{"image_id",
    "keypoints", "score"}]``) -> ``{key: (P, J, 3)}``. In ground truth the score is 1 for v > 0 and
    0 for v = 0; results keep the per-joint values as scores. ``by="file_name"`` keys by the
    image file name (ground truth files only)."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    is_gt = isinstance(doc, dict)
    if is_gt and "annotations" not in doc:
        raise ValueError(f"{path}: lacks field 'annotations'")
    anns = doc["annotations"] if is_gt else doc
    if not isinstance(anns, list):
        raise ValueError(f"{path}: expected a list of annotations, got {type(anns).__name__}")
    names: dict[Any, Any] = {}
    if by == "file_name":
        if not is_gt:
            raise ValueError(f"{path}: by='file_name' needs the 'images' field of a ground-truth file")
        names = {im["id"]: im["file_name"] for im in doc.get("images", [])}
    elif by != "image_id":
        raise ValueError(f"by: expected 'image_id' or 'file_name', got {by!r}")
    out: dict[Any, list[np.ndarray]] = {}
    joints = 0
    for i, ann in enumerate(anns):
        for key in ("image_id", "keypoints"):
            if not isinstance(ann, dict) or key not in ann:
                raise ValueError(f"{path}: annotations[{i}] lacks field {key!r}")
        k = _keypoint_array(ann["keypoints"], None, path, f"annotations[{i}].keypoints")
        if out and len(k) != joints:
            raise ValueError(f"{path}: annotations[{i}].keypoints: expected {joints} joints like annotations[0], "
                             f"got {len(k)}")
        joints = len(k)
        if is_gt:
            k[:, 2] = (k[:, 2] > 0).astype(np.float64)
        key = names.get(ann["image_id"], ann["image_id"]) if by == "file_name" else ann["image_id"]
        out.setdefault(key, []).append(k)
    return {key: np.stack(v) for key, v in out.items()}


# --- VoxelPose prediction pickle ---------------------------------------------------------------
def read_voxelpose_predictions(path: str | Path) -> dict[tuple[int, int], np.ndarray]:
    """The VoxelPose / Faster VoxelPose 2D prediction pickle (e.g.
    ``pred_shelf_maskrcnn_hrnet_coco.pkl``): ``{"{cam}_{frame}": [{"pred": (17, 2 or 3)}]}`` ->
    ``{(cam, frame): (P, 17, 3)}`` in original-image pixels (score 1 when the file has none).

    Pickles run code when loaded: read only files from a trusted source."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"path: {path} {'is not a file' if Path(path).exists() else 'does not exist'}")
    try:
        with open(path, "rb") as f:
            doc = pickle.load(f)  # noqa: S301 - trusted files only, see the docstring
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError, IndexError,
            KeyError) as exc:
        raise ValueError(f"path: {path}: expected a VoxelPose/mmpose 2D prediction pickle, it is not "
                         f"readable as a pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a dict keyed '{{cam}}_{{frame}}', got {type(doc).__name__}")
    out: dict[tuple[int, int], np.ndarray] = {}
    for key, people in doc.items():
        m = re.fullmatch(r"(\d+)_(\d+)", str(key))
        if m is None:
            raise ValueError(f"{path}: key {key!r}: expected '{{cam}}_{{frame}}'")
        arrays = []
        if not isinstance(people, (list, tuple)):
            raise ValueError(f"{path}: [{key!r}]: expected a list of people, got {type(people).__name__}")
        for i, person in enumerate(people):
            if not isinstance(person, dict) or "pred" not in person:
                raise ValueError(f"{path}: [{key!r}][{i}] lacks field 'pred'")
            try:
                pred = np.asarray(person["pred"], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{path}: [{key!r}][{i}]['pred']: expected numbers") from None
            if pred.ndim != 2 or pred.shape[1] not in (2, 3):
                raise ValueError(f"{path}: [{key!r}][{i}]['pred']: expected (J, 2) or (J, 3), got {pred.shape}")
            if pred.shape[1] == 2:
                pred = np.concatenate([pred, np.ones((pred.shape[0], 1))], axis=1)
            arrays.append(pred)
        out[(int(m.group(1)), int(m.group(2)))] = np.stack(arrays) if arrays else np.zeros((0, 17, 3))
    return out


# --- to the model ----------------------------------------------------------------------------
def to_model_joints(keypoints: np.ndarray, source: str | Skeleton, target: str | Skeleton,
                    min_score: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(P, J_src, 3)`` keypoints -> ``(P, J_tgt, 2)`` pixels (NaN where missing: score <=
    ``min_score`` or not derivable) and ``(P, J_tgt)`` scores. 2D only: ``coco17 -> shelf14`` uses
    the Campus head rule (the Shelf correction is 3D)."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    src, dst = get_skeleton(source), get_skeleton(target)
    if keypoints.ndim != 3 or keypoints.shape[1:] != (src.num_joints, 3):
        raise ValueError(f"keypoints: expected (P, {src.num_joints}, 3) for {src.name}, got {keypoints.shape}")
    scores = np.where(keypoints[..., 2] > min_score, keypoints[..., 2], 0.0)
    if dst.name == "shelf14" and src.name != "shelf14":
        from ..core.skeletons import coco17_to_shelf14
        coco, s = convert(keypoints[..., :2], src, "coco17", scores) if src.name != "coco17" else (
            keypoints[..., :2], scores)
        return coco17_to_shelf14(coco, head="campus", scores=s)
    return convert(keypoints[..., :2], src, dst, scores)


def heatmaps_from_keypoints(views: Sequence[np.ndarray], geometries: Sequence[HeatmapGeometry],
                            source: str | Skeleton, target: str | Skeleton, sigma: float = 3.0,
                            use_scores: bool = False, min_score: float = 0.0) -> np.ndarray:
    """Per-view detections ``(P_v, J_src, 3)`` -> model heatmaps ``(V, H, W, J_tgt)`` float32.
    ``use_scores`` draws each Gaussian at the detection score (VoxelPose 'pred'); otherwise at
    amplitude 1 (Faster VoxelPose 'pred', §9.3)."""
    pixels, amplitude = [], []
    for v in views:
        p, s = to_model_joints(v, source, target, min_score)
        pixels.append(p)
        amplitude.append(s if use_scores else (s > 0).astype(np.float64))
    return render_heatmaps(pixels, geometries, sigma, amplitude=amplitude)


# --- which skeleton the detections are in ----------------------------------------------------------
#: A person's eyes lie within this share of its joints' bounding-box diagonal from its nose.
_EYE_TO_NOSE_MAX = 0.08


def skeleton_fit(people: np.ndarray, skeleton: str | Skeleton, min_score: float = 0.1) -> np.ndarray:
    """For each detected person ``(P, J, 3)`` read as ``skeleton``: whether its eyes lie next to
    its nose (within :data:`_EYE_TO_NOSE_MAX` of the person's size, the diagonal of the bounding
    box of all its joints), as in every real body. Reading BODY_25 data as BODY_25B (or back)
    puts the neck, shoulders or ankles where the eyes should be. Returns ``(P,)`` floats: 1 fits,
    0 does not, NaN when the nose or both eyes are missing."""
    sk = get_skeleton(skeleton)
    people = np.asarray(people, dtype=np.float64)
    nose, eyes = sk.index("nose"), [sk.index("l_eye"), sk.index("r_eye")]
    out = np.full(len(people), np.nan)
    for p, person in enumerate(people):
        ok = person[:, 2] > min_score
        if ok.sum() < 5 or not ok[nose] or not ok[eyes].any():
            continue
        xy = person[ok, :2]
        size = float(np.linalg.norm(xy.max(0) - xy.min(0)))
        if size <= 0:
            continue
        dist = max(float(np.linalg.norm(person[e, :2] - person[nose, :2])) for e in eyes if ok[e])
        out[p] = float(dist <= _EYE_TO_NOSE_MAX * size)
    return out


def check_keypoint_skeleton(people: Sequence[np.ndarray], skeleton: str, alternatives: Sequence[str],
                            where: str = "skeleton") -> None:
    """Raises when detections ``people`` (a list of ``(P, J, 3)``, e.g. several frames and views)
    clearly are in one of ``alternatives`` rather than ``skeleton`` (same joint count): fewer
    than 30 % of the people fit ``skeleton`` by :func:`skeleton_fit` and more than 70 % fit the
    other, over at least 3 people. Too few people to judge: no error.

    Raises:
        ValueError: naming ``where``, the skeleton given and the one the data fit.
    """
    J = get_skeleton(skeleton).num_joints
    batch = [np.asarray(p, dtype=np.float64) for p in people if len(p)]
    if not batch:
        return
    stacked = np.concatenate(batch)
    given = skeleton_fit(stacked, skeleton)
    judged = ~np.isnan(given)
    if judged.sum() < 3 or given[judged].mean() >= 0.3:
        return
    for other in alternatives:
        if other == skeleton or get_skeleton(other).num_joints != J:
            continue
        fit = skeleton_fit(stacked, other)
        ok = ~np.isnan(fit)
        if ok.sum() >= 3 and fit[ok].mean() > 0.7:
            raise ValueError(f"{where}: the keypoints do not look like {skeleton} ({100 * given[judged].mean():.0f} % "
                             f"of {int(judged.sum())} people have their eyes next to their nose when read as "
                             f"{skeleton}, {100 * fit[ok].mean():.0f} % as {other}): pass --skeleton {other}")
