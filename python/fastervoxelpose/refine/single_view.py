"""Joints that only one view sees: the network's joint moved onto that view's ray.

A joint with a single observation cannot be triangulated, but the observation still fixes two
of its three coordinates: the joint lies on the ray through the observed pixel. The network's
estimate is moved to the closest point of that ray, which keeps the network's depth along the
ray and takes the view's (far more precise) direction. With several observations that could not
be triangulated (they disagree), the ray nearest the network's joint is used.
"""

from __future__ import annotations

import numpy as np

from .triangulation import RigArrays, undistort_pixels

__all__ = ["onto_rays"]


def onto_rays(cams: RigArrays, pixels: np.ndarray, weights: np.ndarray, prior: np.ndarray,
              max_move_mm: float | np.ndarray = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Moves each prior point onto the nearest ray of its observations.

    Args:
        cams: the rig (:meth:`RigArrays.from_rig`).
        pixels: ``(N, V, 2)`` observed pixels (distorted, original image); NaN = not observed.
        weights: ``(N, V)`` confidences, 0 = not observed.
        prior: ``(N, 3)`` world mm, the estimate to move (the network's joints).
        max_move_mm: ``(N,)`` or a scalar: a ray farther than this from the prior is not used.

    Returns:
        ``points`` ``(N, 3)``, the moved points (NaN where no observed ray lies in front of the
        camera within ``max_move_mm``), and ``view`` ``(N,)`` the view used (-1 none).
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    prior = np.asarray(prior, dtype=np.float64)
    N, V = pixels.shape[:2]
    observed = (np.asarray(weights) > 0) & np.isfinite(pixels).all(axis=-1) & np.isfinite(prior).all(axis=-1)[:, None]
    xy = np.nan_to_num(undistort_pixels(cams, pixels))                               # (N, V, 2)
    # the ray's world direction R^T (x, y, 1), unit length
    d = np.einsum("vij,nvi->nvj", cams.R, np.concatenate([xy, np.ones((N, V, 1))], axis=-1))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    rel = np.nan_to_num(prior)[:, None, :] - cams.centre[None]                        # (N, V, 3)
    t = (rel * d).sum(axis=-1)                                                        # depth along the ray
    foot = cams.centre[None] + t[..., None] * d
    dist = np.linalg.norm(foot - np.nan_to_num(prior)[:, None, :], axis=-1)
    limit = np.broadcast_to(np.asarray(max_move_mm, dtype=np.float64), (N,))[:, None]
    usable = observed & (t > 0) & (dist <= limit)
    dist = np.where(usable, dist, np.inf)
    view = np.argmin(dist, axis=1)
    found = np.isfinite(dist[np.arange(N), view])
    points = np.where(found[:, None], foot[np.arange(N), view], np.nan)
    return points, np.where(found, view, -1)
