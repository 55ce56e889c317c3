"""Multi-view triangulation of 2D observations: undistortion, confidence-weighted DLT, then
Gauss-Newton on the reprojection error, robust to one outlier view.

Every function works on a batch of ``N`` points seen by the ``V`` cameras of a rig at once, in the
Rust core (``rust/src/triangulation.rs``, one thread; the numpy implementation it replaced is the
reference in ``tests/test_refine_kernels.py``). An observation is a pixel in the original image
(distorted, as a 2D detector reports it) with a weight (its confidence, 0 = not observed).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..core import kernels
from ..core.cameras import CameraRig

__all__ = ["RigArrays", "Triangulation", "undistort_pixels", "project_pixels", "triangulate"]


@dataclass(frozen=True)
class RigArrays:
    """A rig's cameras as stacked arrays: ``R`` ``(V, 3, 3)``, ``centre`` ``(V, 3)``, ``focal``
    ``(V, 2)`` (fx, fy), ``principal`` ``(V, 2)`` (cx, cy), ``dist`` ``(V, 5)``."""

    R: np.ndarray
    centre: np.ndarray
    focal: np.ndarray
    principal: np.ndarray
    dist: np.ndarray

    @classmethod
    def from_rig(cls, rig: CameraRig) -> "RigArrays":
        return cls(R=np.stack([c.R for c in rig]), centre=np.stack([c.centre for c in rig]),
                   focal=np.array([[c.fx, c.fy] for c in rig]), principal=np.array([[c.cx, c.cy] for c in rig]),
                   dist=np.stack([c.dist for c in rig]))

    @property
    def num_views(self) -> int:
        return len(self.R)

    def __getstate__(self) -> dict[str, object]:
        """Pickled (and deep-copied) without :attr:`core`, which is rebuilt on first use."""
        return {name: value for name, value in self.__dict__.items() if name != "core"}

    @cached_property
    def core(self) -> kernels.Cameras:
        """The cameras as the Rust core takes them (packed as :meth:`Camera.packed`, checked once)."""
        V = self.num_views
        return kernels.Cameras(np.ascontiguousarray(np.concatenate(
            [self.R.reshape(V, 9), self.centre, self.focal, self.principal, self.dist], axis=1), dtype=np.float64))


def undistort_pixels(cams: RigArrays, pixels: np.ndarray) -> np.ndarray:
    """Pixels ``(N, V, 2)`` (view ``v`` in camera ``v``) -> undistorted normalised image
    coordinates ``(N, V, 2)`` (``x_cam / z``), by OpenCV's fixed-point iteration (until it moves
    less than 1e-12, at most 20 times). NaN stays NaN."""
    return kernels.undistort_pixels(cams.core, np.ascontiguousarray(pixels, dtype=np.float64))


def project_pixels(cams: RigArrays, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(N, 3)`` -> pixels ``(N, V, 2)`` through every camera (with distortion) and
    depth ``(N, V)`` (the camera z; a pixel is meaningful only where it is > 0)."""
    return kernels.project_pixels(cams.core, np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3))


@dataclass
class Triangulation:
    """Per point: ``points`` ``(N, 3)`` world mm (NaN where fewer than two views agree),
    ``used`` ``(N, V)`` the views kept, ``residual_px`` ``(N, V)`` the reprojection error of
    every observed view in pixels (NaN where not observed), ``rms_px`` ``(N,)`` over the used
    views (NaN where no point)."""

    points: np.ndarray
    used: np.ndarray
    residual_px: np.ndarray
    rms_px: np.ndarray

    @property
    def views(self) -> np.ndarray:
        """``(N,)`` the number of views each point was triangulated from (0: none)."""
        return np.where(np.isfinite(self.points[:, 0]), self.used.sum(axis=1), 0)


def triangulate(cams: RigArrays, pixels: np.ndarray, weights: np.ndarray, agree_px: np.ndarray | float,
                steps: int = 3) -> Triangulation:
    """Triangulates ``N`` points from their observations.

    Confidence-weighted DLT on the undistorted rays, then ``steps`` Gauss-Newton steps on the
    reprojection error. Robust to outlier views: a point seen by three or more views whose
    views disagree (a residual over ``agree_px``) is solved again without each view in turn, keeping
    the solution that fits its remaining views best, and so on while they disagree and three or
    more views remain. A point whose used views still disagree by more than ``agree_px``
    (or that has fewer than two views, or lies behind a used camera) is NaN: the caller keeps its
    prior estimate there.

    Args:
        cams: the rig (:meth:`RigArrays.from_rig`).
        pixels: ``(N, V, 2)`` observed pixels (distorted, original image); NaN = not observed.
        weights: ``(N, V)`` confidences, 0 = not observed.
        agree_px: ``(N, V)`` or a scalar: the residual, in pixels, up to which a view agrees.
        steps: Gauss-Newton steps.

    Returns:
        The :class:`Triangulation`.
    """
    pixels = np.ascontiguousarray(pixels, dtype=np.float64)
    if pixels.ndim != 3 or pixels.shape[1:] != (cams.num_views, 2):
        raise ValueError(f"pixels: expected (N, {cams.num_views}, 2) for the rig's views, got {pixels.shape}")
    N, V = pixels.shape[:2]
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if weights.shape != (N, V):
        raise ValueError(f"weights: expected {(N, V)} (one per pixel), got {weights.shape}")
    if not isinstance(steps, (int, np.integer)) or steps < 0:
        raise ValueError(f"steps: expected an integer >= 0, got {steps!r}")
    gate = np.ascontiguousarray(np.broadcast_to(np.asarray(agree_px, dtype=np.float64), (N, V)))
    return Triangulation(*kernels.triangulate_points(cams.core, pixels, weights, gate, int(steps)))
