"""Marker names and axes of the exported files.

Every export names a joint as Pose2Sim and its OpenSim models do (``RHip``, ``LKnee``, ``Neck``,
``Hip``, ...: :data:`MARKER_NAMES`). A skeleton without a neck or a mid-hip joint (COCO-17) gets
them as the shoulder / hip midpoints (:func:`marker_set`), as Pose2Sim's own COCO skeleton does:
OpenSim's scaling and the BVH root need them.

Axes: the rig's world is z up, millimetres. TRC and BVH are y up (OpenSim, Blender's BVH import):
``(X, Y, Z)_file = (y, z, x)_world``, Pose2Sim's z-up -> y-up permutation (:func:`world_to_y_up`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.skeletons import get_skeleton
from ..tracking.trajectories import Trajectory

__all__ = ["MARKER_NAMES", "MarkerSet", "marker_set", "world_to_y_up", "y_up_to_world"]

#: Our joint names -> Pose2Sim / OpenSim marker names.
MARKER_NAMES: dict[str, str] = {
    "nose": "Nose", "l_eye": "LEye", "r_eye": "REye", "l_ear": "LEar", "r_ear": "REar",
    "l_shoulder": "LShoulder", "r_shoulder": "RShoulder", "l_elbow": "LElbow", "r_elbow": "RElbow",
    "l_wrist": "LWrist", "r_wrist": "RWrist", "l_hip": "LHip", "r_hip": "RHip", "l_knee": "LKnee",
    "r_knee": "RKnee", "l_ankle": "LAnkle", "r_ankle": "RAnkle", "neck": "Neck", "mid_hip": "Hip",
    "head_top": "Head", "upper_neck": "UpperNeck", "l_big_toe": "LBigToe", "r_big_toe": "RBigToe",
    "l_small_toe": "LSmallToe", "r_small_toe": "RSmallToe", "l_heel": "LHeel", "r_heel": "RHeel",
    "bottom_head": "BottomHead", "top_head": "Head",
}

#: Markers derived as a midpoint when the skeleton lacks them.
_DERIVED = {"Neck": ("LShoulder", "RShoulder"), "Hip": ("LHip", "RHip")}


@dataclass(frozen=True)
class MarkerSet:
    """One trajectory as named markers: ``names`` ``(M,)``, ``positions`` ``(T, M, 3)`` world mm
    (NaN where missing) and ``confidence`` ``(T, M)``."""

    names: tuple[str, ...]
    positions: np.ndarray
    confidence: np.ndarray


def marker_set(trajectory: Trajectory) -> MarkerSet:
    """The trajectory's joints under their marker names, plus the derived ``Neck`` / ``Hip``
    (confidence: the lower of the two joints') when the skeleton lacks them.

    Raises:
        ValueError: a joint without a marker name, or a skeleton of another joint count.
    """
    sk = get_skeleton(trajectory.skeleton)
    if sk.num_joints != trajectory.num_joints:
        raise ValueError(f"trajectory {trajectory.id}: {trajectory.num_joints} joints, skeleton {sk.name} has "
                         f"{sk.num_joints}")
    missing = [j for j in sk.joints if j not in MARKER_NAMES]
    if missing:
        raise ValueError(f"skeleton {sk.name}: no marker name for joints {missing}")
    names = [MARKER_NAMES[j] for j in sk.joints]
    positions = [trajectory.joints[:, i] for i in range(sk.num_joints)]
    confidence = [trajectory.confidence[:, i] for i in range(sk.num_joints)]
    for name, (a, b) in _DERIVED.items():
        if name not in names and a in names and b in names:
            ia, ib = names.index(a), names.index(b)
            names.append(name)
            positions.append((positions[ia] + positions[ib]) / 2)
            confidence.append(np.minimum(confidence[ia], confidence[ib]))
    return MarkerSet(tuple(names), np.stack(positions, axis=1), np.stack(confidence, axis=1))


def world_to_y_up(points: np.ndarray) -> np.ndarray:
    """World (z up) ``(..., 3)`` -> y-up file axes ``(y, z, x)`` (same units)."""
    points = np.asarray(points)
    return points[..., [1, 2, 0]]


def y_up_to_world(points: np.ndarray) -> np.ndarray:
    """The inverse of :func:`world_to_y_up`."""
    points = np.asarray(points)
    return points[..., [2, 0, 1]]
