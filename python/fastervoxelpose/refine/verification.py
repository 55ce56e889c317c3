"""Verification: which candidate poses are people, and which 2D evidence is theirs.

Candidates are visited best first (the weight of their views-and-joints that agree with a first
triangulation times the network's score; ties by that weight, then the score). Each takes the 2D evidence of every view that no
earlier pose took; a candidate left with fewer than ``min_views`` supporting views (a view
supports with ``min_joints`` joints) is a ghost: its evidence is explained by other poses, or it
never had two views. A candidate within ``nms_mm`` (mean joint distance) of an accepted pose is
a duplicate (3D non-maximum suppression on whole poses). Accepted poses keep their evidence,
given to no other pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .association import Observations

__all__ = ["Selection", "select_poses", "mean_joint_distances"]


@dataclass
class Selection:
    """``accepted`` (indices of the candidates, best first), ``ghosts`` and ``duplicates`` (the
    rejected ones) and, per accepted pose, the observations it keeps (``observations``, one row
    per accepted pose, in ``accepted`` order)."""

    accepted: list[int]
    ghosts: list[int]
    duplicates: list[int]
    observations: Observations


def mean_joint_distances(pose: np.ndarray, others: np.ndarray) -> np.ndarray:
    """The mean distance of ``pose`` ``(J, 3)`` to each of ``others`` ``(A, J, 3)`` over the
    joints finite in both (inf where none are): ``(A,)``."""
    d = np.linalg.norm(others - pose, axis=-1)                                 # (A, J)
    finite = np.isfinite(d)
    count = finite.sum(axis=1)
    total = np.where(finite, d, 0.0).sum(axis=1)
    return np.where(count > 0, total / np.maximum(count, 1), np.inf)


def _is_taken(keys: np.ndarray, taken: np.ndarray) -> np.ndarray:
    """Which ``keys`` (>= 0) are in the sorted array ``taken``."""
    if not len(taken):
        return np.zeros(keys.shape, bool)
    at = np.minimum(np.searchsorted(taken, keys), len(taken) - 1)
    return (taken[at] == keys) & (keys >= 0)


def select_poses(order: np.ndarray, observations: Observations, agree: np.ndarray, joints: np.ndarray,
                 min_views: int, min_joints: int, nms_mm: float,
                 rematch: Callable[[int, np.ndarray, set[int]], Observations] | None = None) -> Selection:
    """Greedy verification (see the module docstring).

    Args:
        order: candidate indices, best first.
        observations: ``(K, V, J)`` the evidence each candidate would use alone.
        agree: ``(K, V, J)`` which of those observations agreed with the first triangulation.
        joints: ``(K, J, 3)`` candidate joints for the duplicate test (NaN where unknown).
        min_views, min_joints, nms_mm: see the module docstring.
        rematch: for keypoints, ``rematch(k, lost_views, taken_keys)`` gives candidate ``k``'s
            observations ``(1, V, J)`` with another, untaken 2D person in the views whose first
            choice was taken (the association's next best within its gate).

    Returns:
        The :class:`Selection`.
    """
    K, V, J = observations.weights.shape
    taken: set[int] = set()
    taken_sorted = np.zeros(0, np.int64)  # the same keys, sorted, for the membership tests
    accepted: list[int] = []
    ghosts: list[int] = []
    duplicates: list[int] = []
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for k in (int(i) for i in order):
        pixels, weights, keys = observations.pixels[k], observations.weights[k].copy(), observations.keys[k]
        usable = (weights > 0) & agree[k]
        lost = _is_taken(keys, taken_sorted)
        if rematch is not None and lost.any():
            lost_views = lost.any(axis=1)
            again = rematch(k, lost_views, taken)
            pixels = np.where(lost_views[:, None, None], again.pixels[0], pixels)
            keys = np.where(lost_views[:, None], again.keys[0], keys)
            weights = np.where(lost_views[:, None], again.weights[0], weights)
            usable = np.where(lost_views[:, None], weights > 0, usable)
            lost = _is_taken(keys, taken_sorted)
        usable &= ~lost
        support = usable.sum(axis=1) >= min_joints
        if support.sum() < min_views:
            ghosts.append(k)
            continue
        if accepted and (mean_joint_distances(joints[k], joints[accepted]) < nms_mm).any():
            duplicates.append(k)
            continue
        keep = usable & support[:, None]
        accepted.append(k)
        taken_sorted = np.union1d(taken_sorted, keys[keep])
        taken.update(taken_sorted.tolist())
        rows.append((np.where(keep[..., None], pixels, np.nan), np.where(keep, weights, 0.0),
                     np.where(keep, keys, -1)))
    if rows:
        obs = Observations(*(np.stack(parts) for parts in zip(*rows)))
    else:
        obs = Observations(np.zeros((0, V, J, 2)), np.zeros((0, V, J)), np.zeros((0, V, J), np.int64))
    return Selection(accepted, ghosts, duplicates, obs)
