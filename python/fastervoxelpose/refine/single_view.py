"""Joints that only one view sees: the network's joint moved onto that view's ray.

A joint with a single observation cannot be triangulated, but the observation still fixes two
of its three coordinates: the joint lies on the ray through the observed pixel. What is left is
the depth along the ray: :func:`onto_rays` takes the prior's (the closest point of the ray to
the prior joint). With several observations that could not be triangulated (they disagree), the
ray nearest the prior is used.

(Placing the joint at its limb's length from a triangulated neighbour instead was measured and
not kept: on the Shelf and Campus validation scenes it gained 0.2 mm clean and lost 0.3-0.9 mm
with detector noise, docs/MODEL_ZOO.md.)
"""

from __future__ import annotations

import numpy as np

from .triangulation import RigArrays, undistort_pixels

__all__ = ["onto_rays"]


def _rays(cams: RigArrays, pixels: np.ndarray, weights: np.ndarray, prior: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per point the observed ray nearest ``prior``: its origin ``(N, 3)``, unit direction
    ``(N, 3)`` (NaN where none: no observation in front of its camera) and view ``(N,)`` (-1)."""
    N, V = pixels.shape[:2]
    observed = (np.asarray(weights) > 0) & np.isfinite(pixels).all(axis=-1) & np.isfinite(prior).all(axis=-1)[:, None]
    xy = np.nan_to_num(undistort_pixels(cams, pixels))                               # (N, V, 2)
    d = np.einsum("vij,nvi->nvj", cams.R, np.concatenate([xy, np.ones((N, V, 1))], axis=-1))  # R^T (x, y, 1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    rel = np.nan_to_num(prior)[:, None, :] - cams.centre[None]                        # (N, V, 3)
    t = (rel * d).sum(axis=-1)
    dist = np.linalg.norm(rel - t[..., None] * d, axis=-1)
    dist = np.where(observed & (t > 0), dist, np.inf)
    view = np.argmin(dist, axis=1) if V else np.zeros(N, np.int64)
    found = np.isfinite(dist[np.arange(N), view]) if V else np.zeros(N, bool)
    origin = np.where(found[:, None], cams.centre[view], np.nan)
    direction = np.where(found[:, None], d[np.arange(N), view], np.nan)
    return origin, direction, np.where(found, view, -1)


def onto_rays(cams: RigArrays, pixels: np.ndarray, weights: np.ndarray, prior: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Moves each prior point to the closest point of its nearest observed ray.

    Args:
        cams: the rig (:meth:`RigArrays.from_rig`).
        pixels: ``(N, V, 2)`` observed pixels (distorted, original image); NaN = not observed.
        weights: ``(N, V)`` confidences, 0 = not observed.
        prior: ``(N, 3)`` world mm, the estimate to move (the network's joints).

    Returns:
        ``points`` ``(N, 3)`` (NaN where no observed ray lies in front of its camera) and ``view``
        ``(N,)`` the view used (-1 none).
    """
    pixels, prior = np.asarray(pixels, dtype=np.float64), np.asarray(prior, dtype=np.float64)
    origin, d, view = _rays(cams, pixels, weights, prior)
    t = ((prior - origin) * d).sum(axis=-1)
    return origin + t[:, None] * d, view
