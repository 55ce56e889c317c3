"""Named joint sets with limbs, left/right pairs, and conversions between them.

Skeletons: ``panoptic15`` (the Panoptic model's joints, first 15 of Panoptic ``joints19``),
``panoptic19``, ``coco17`` (the Shelf/Campus model's joints), ``shelf14`` (Shelf/Campus ground
truth, also used for Campus), ``body25`` and ``body25b`` (OpenPose), ``halpe26`` (AlphaPose /
RTMPose HALPE_26) and ``wholebody23`` (the body and feet of COCO-WholeBody). Joint orders follow
docs/METHOD.md §8 and the OpenPose model definitions.

Conversions are linear maps: every target joint is a weighted mean of source joints, so they work
on 2D pixels and 3D points alike (``(..., J, D)``) and carry a score/visibility column through
(``min`` over the source joints used). A target joint that the source skeleton cannot provide
(e.g. eyes from ``shelf14``) is NaN with score 0. COCO-17 -> Shelf-14 has the Shelf head
correction of the reference (:func:`coco17_to_shelf14`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """A joint set: ordered ``joints`` names, ``limbs`` (index pairs) and the left/right ``flip``
    permutation (``points[..., flip, :]`` mirrors the labels)."""

    name: str
    joints: tuple[str, ...]
    limbs: tuple[tuple[int, int], ...]
    flip: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        n = len(self.joints)
        for a, b in self.limbs:
            if not (0 <= a < n and 0 <= b < n):
                raise ValueError(f"{self.name}: limb ({a}, {b}) outside 0..{n - 1}")
        flip = self.flip or tuple(_flip_from_names(self.joints))
        if sorted(flip) != list(range(n)):
            raise ValueError(f"{self.name}: flip must be a permutation of 0..{n - 1}")
        object.__setattr__(self, "flip", tuple(flip))

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    def index(self, joint: str) -> int:
        try:
            return self.joints.index(joint)
        except ValueError:
            raise ValueError(f"{self.name}: no joint {joint!r}; joints are {list(self.joints)}") from None


def _flip_from_names(joints: tuple[str, ...]) -> list[int]:
    out = []
    for name in joints:
        other = name.replace("l_", "#").replace("r_", "l_").replace("#", "r_") if name[:2] in ("l_", "r_") else name
        out.append(joints.index(other) if other in joints else joints.index(name))
    return out


PANOPTIC15 = Skeleton("panoptic15", (
    "neck", "nose", "mid_hip", "l_shoulder", "l_elbow", "l_wrist", "l_hip", "l_knee", "l_ankle",
    "r_shoulder", "r_elbow", "r_wrist", "r_hip", "r_knee", "r_ankle"),
    ((0, 1), (0, 2), (0, 3), (3, 4), (4, 5), (0, 9), (9, 10), (10, 11), (2, 6), (6, 7), (7, 8),
     (2, 12), (12, 13), (13, 14)))

PANOPTIC19 = Skeleton("panoptic19", PANOPTIC15.joints + ("l_eye", "l_ear", "r_eye", "r_ear"),
                      PANOPTIC15.limbs + ((1, 15), (15, 16), (1, 17), (17, 18)))

COCO17 = Skeleton("coco17", (
    "nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
    "l_wrist", "r_wrist", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle"),
    ((0, 1), (0, 2), (1, 2), (1, 3), (2, 4), (3, 5), (4, 6), (5, 7), (7, 9), (6, 8), (8, 10), (5, 11),
     (11, 13), (13, 15), (6, 12), (12, 14), (14, 16), (5, 6), (11, 12)))

SHELF14 = Skeleton("shelf14", (
    "r_ankle", "r_knee", "r_hip", "l_hip", "l_knee", "l_ankle", "r_wrist", "r_elbow", "r_shoulder",
    "l_shoulder", "l_elbow", "l_wrist", "bottom_head", "top_head"),
    ((0, 1), (1, 2), (3, 4), (4, 5), (2, 3), (6, 7), (7, 8), (9, 10), (10, 11), (2, 8), (3, 9),
     (8, 12), (9, 12), (12, 13)))

BODY25 = Skeleton("body25", (
    "nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist", "mid_hip",
    "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle", "r_eye", "l_eye", "r_ear", "l_ear",
    "l_big_toe", "l_small_toe", "l_heel", "r_big_toe", "r_small_toe", "r_heel"),
    ((1, 0), (1, 2), (2, 3), (3, 4), (1, 5), (5, 6), (6, 7), (1, 8), (8, 9), (9, 10), (10, 11), (8, 12),
     (12, 13), (13, 14), (0, 15), (15, 17), (0, 16), (16, 18), (14, 19), (19, 20), (14, 21), (11, 22),
     (22, 23), (11, 24)))

BODY25B = Skeleton("body25b", COCO17.joints + (
    "upper_neck", "head_top", "l_big_toe", "l_small_toe", "l_heel", "r_big_toe", "r_small_toe", "r_heel"),
    ((0, 1), (0, 2), (1, 3), (2, 4), (5, 7), (7, 9), (6, 8), (8, 10), (5, 6), (5, 11), (6, 12), (11, 12),
     (11, 13), (13, 15), (12, 14), (14, 16), (17, 0), (17, 18), (5, 17), (6, 17), (15, 19), (19, 20),
     (15, 21), (16, 22), (22, 23), (16, 24)))

#: HALPE_26 (AlphaPose; Pose2Sim's default through rtmlib's RTMPose halpe26 models): COCO-17, then
#: head top, neck, mid-hip and the feet.
HALPE26 = Skeleton("halpe26", COCO17.joints + (
    "head_top", "neck", "mid_hip", "l_big_toe", "r_big_toe", "l_small_toe", "r_small_toe", "l_heel", "r_heel"),
    COCO17.limbs[:17] + ((17, 18), (18, 5), (18, 6), (18, 19), (19, 11), (19, 12), (15, 20), (15, 22), (15, 24),
                         (16, 21), (16, 23), (16, 25)))

#: The body part of COCO-WholeBody (its first 23 of 133 keypoints): COCO-17, then the feet.
WHOLEBODY23 = Skeleton("wholebody23", COCO17.joints + (
    "l_big_toe", "l_small_toe", "l_heel", "r_big_toe", "r_small_toe", "r_heel"),
    COCO17.limbs + ((15, 17), (15, 18), (15, 19), (16, 20), (16, 21), (16, 22)))

SKELETONS: dict[str, Skeleton] = {s.name: s for s in (PANOPTIC15, PANOPTIC19, COCO17, SHELF14, BODY25, BODY25B,
                                                      HALPE26, WHOLEBODY23)}


def get_skeleton(name: str | Skeleton) -> Skeleton:
    if isinstance(name, Skeleton):
        return name
    if name not in SKELETONS:
        raise ValueError(f"skeleton: expected one of {sorted(SKELETONS)}, got {name!r}")
    return SKELETONS[name]


#: Target joints that are a mean of other (named) joints, for skeletons that lack them.
_DERIVED: dict[str, tuple[str, ...]] = {
    "neck": ("l_shoulder", "r_shoulder"),
    "mid_hip": ("l_hip", "r_hip"),
}


def conversion_matrix(source: str | Skeleton, target: str | Skeleton) -> np.ndarray:
    """``(J_target, J_source)`` weights: ``target = W @ source``. A row of zeros means the target
    joint cannot be made from the source. Same-name joints are copied; ``neck`` and ``mid_hip``
    fall back to the shoulder / hip midpoints. (Note: the COCO/OpenPose shoulder midpoint sits a
    few cm below Panoptic's neck; the models are trained with one convention per skeleton.)"""
    src, dst = get_skeleton(source), get_skeleton(target)
    W = np.zeros((dst.num_joints, src.num_joints))
    for i, name in enumerate(dst.joints):
        if name in src.joints:
            W[i, src.index(name)] = 1.0
        elif name in _DERIVED and all(p in src.joints for p in _DERIVED[name]):
            for p in _DERIVED[name]:
                W[i, src.index(p)] = 1.0 / len(_DERIVED[name])
    return W


def convert(points: np.ndarray, source: str | Skeleton, target: str | Skeleton,
            scores: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(..., J_source, D)`` -> ``(..., J_target, D)`` and scores ``(..., J_target)``.

    ``scores`` (``(..., J_source)``; default: 1 where the point is finite) weighs nothing: a target
    joint gets the minimum score of the source joints it uses, and NaN / score 0 when any of them is
    missing (NaN or score <= 0) or when the source has no such joint. For ``coco17 -> shelf14``
    use :func:`coco17_to_shelf14`, which adds the reference's head joints."""
    src, dst = get_skeleton(source), get_skeleton(target)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim < 2 or points.shape[-2] != src.num_joints:
        raise ValueError(f"points: expected (..., {src.num_joints}, D) for {src.name}, got {points.shape}")
    if scores is None:
        scores = np.all(np.isfinite(points), axis=-1).astype(np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    if scores.shape != points.shape[:-1]:
        raise ValueError(f"scores: expected {points.shape[:-1]}, got {scores.shape}")
    W = conversion_matrix(src, dst)
    if dst.name == "shelf14" and src.name != "shelf14":
        if src.name != "coco17":
            points, scores = convert(points, src, "coco17", scores)
        return coco17_to_shelf14(points, scores=scores)
    present = (scores > 0) & np.all(np.isfinite(points), axis=-1)
    filled = np.where(present[..., None], points, 0.0)
    out = np.einsum("ts,...sd->...td", W, filled)
    used = W > 0
    # score: min over the used source joints; missing if any used joint is missing
    s = np.where(present, scores, 0.0)
    big = np.where(used, s[..., None, :], np.inf)
    out_scores = np.min(big, axis=-1)
    out_scores[..., ~used.any(axis=1)] = 0.0
    ok = out_scores > 0
    out[~ok] = np.nan
    return out, np.where(ok, out_scores, 0.0)


#: The first 12 Shelf/Campus joints as COCO-17 indices (reference section 8).
COCO17_TO_SHELF14_BODY = (16, 14, 12, 11, 13, 15, 10, 8, 6, 5, 7, 9)


def coco17_to_shelf14(points: np.ndarray, head: str = "shelf",
                      scores: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """COCO-17 ``(..., 17, D)`` -> Shelf/Campus-14 ``(..., 14, D)`` as the reference evaluates.

    Body joints are copied (:data:`COCO17_TO_SHELF14_BODY`). Head: with ``m`` the shoulder
    midpoint and ``c`` the ear midpoint, ``bottom = (m + c)/2`` and ``top = bottom + 2 (c -
    bottom)`` (``head="campus"``). ``head="shelf"`` (3D, z up) adds the reference's correction
    from the nose ``n``: ``top' = m + (n - m) * (0.75, 0.75, 1.5)``, ``bottom' = m + (n - m)/2``,
    then ``top = 0.75 top' + 0.25 top`` and ``bottom = 0.75 bottom' + 0.25 bottom``."""
    if head not in ("shelf", "campus"):
        raise ValueError(f"head: expected 'shelf' or 'campus', got {head!r}")
    points = np.asarray(points, dtype=np.float64)
    if points.ndim < 2 or points.shape[-2] != 17:
        raise ValueError(f"points: expected (..., 17, D) COCO-17, got {points.shape}")
    D = points.shape[-1]
    if head == "shelf" and D != 3:
        raise ValueError(f"points: the Shelf head correction is defined in 3D (z up), got D = {D}")
    if scores is None:
        scores = np.all(np.isfinite(points), axis=-1).astype(np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    out = np.empty(points.shape[:-2] + (14, D))
    out[..., :12, :] = points[..., COCO17_TO_SHELF14_BODY, :]
    out_scores = np.empty(points.shape[:-2] + (14,))
    out_scores[..., :12] = scores[..., COCO17_TO_SHELF14_BODY]
    mid_sho = (points[..., 5, :] + points[..., 6, :]) / 2
    head_centre = (points[..., 3, :] + points[..., 4, :]) / 2
    bottom = (mid_sho + head_centre) / 2
    top = bottom + 2 * (head_centre - bottom)
    used = [3, 4, 5, 6]
    if head == "shelf":
        nose = points[..., 0, :]
        top_n = mid_sho + (nose - mid_sho) * np.array([0.75, 0.75, 1.5])
        bottom_n = mid_sho + 0.5 * (nose - mid_sho)
        top = 0.75 * top_n + 0.25 * top
        bottom = 0.75 * bottom_n + 0.25 * bottom
        used = [0, 3, 4, 5, 6]
    out[..., 12, :] = bottom
    out[..., 13, :] = top
    head_score = np.min(scores[..., used], axis=-1)
    out_scores[..., 12] = head_score
    out_scores[..., 13] = head_score
    missing = ~(out_scores > 0) | ~np.all(np.isfinite(out), axis=-1)
    out[missing] = np.nan
    return out, np.where(missing, 0.0, out_scores)


def pose_root(poses: Any, root: str | Skeleton | Sequence[int]) -> Any:
    """The root of each pose: ``(..., J, 3)`` -> ``(..., 3)``, numpy arrays or torch tensors alike.

    Args:
        poses: joints, the joint axis second to last.
        root: the root joints' indices (:attr:`ModelConfig.root_joints
            <fastervoxelpose.core.config.ModelConfig.root_joints>`), averaged; or a skeleton (or its
            name), whose root is its mid-hip joint, else the mean of its two hips, else (a joint
            set without hips, numpy only) the mean of every joint, NaN joints ignored.

    Returns:
        The roots, of the type of ``poses``.
    """
    if isinstance(root, (str, Skeleton)):
        skeleton = get_skeleton(root)
        if "mid_hip" in skeleton.joints:
            root = [skeleton.index("mid_hip")]
        elif "l_hip" in skeleton.joints and "r_hip" in skeleton.joints:
            root = [skeleton.index("l_hip"), skeleton.index("r_hip")]
        else:
            with warnings.catch_warnings():  # a pose whose joints are all NaN has a NaN root
                warnings.simplefilter("ignore", RuntimeWarning)
                return np.nanmean(poses, axis=-2)
    return poses[..., list(root), :].mean(-2)
