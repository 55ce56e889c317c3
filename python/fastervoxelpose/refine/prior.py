"""The network's joint as a prior of the triangulation.

Two views fix a joint's position across their rays well and its depth along them poorly, and
with detector noise one of two peaks is often off: on the validation scenes the joints that two
views triangulate were no closer to the truth than the network's own joints (mean 62 mm on the
Shelf rig, with noise). The network's joint is an independent estimate, so each triangulated
joint becomes the maximum a posteriori point of its views and a Gaussian prior at the network's
joint (moved by the pose's mean error, :func:`fastervoxelpose.refine._shifted`):

    argmin_X  sum_v |pi_v(X) - x_v|^2 / s^2  +  |X - X_prior|^2 / prior_mm^2

one Gauss-Newton step from the triangulated point (where the first sum is at its minimum).
The views' noise ``s`` is measured, not assumed: it is the median reprojection residual of the
pose's joints that three or more views see (their views disagree only by their noise), or the
frame's where the pose has fewer than three such joints. Clean views then keep their joints
(a residual of a pixel or less against a prior of 50 mm); noisy ones lean on the network where
they are weakest, along the rays. A frame with no joint that three views see has no measure of
its noise and keeps the triangulated joints (a two-camera rig). docs/MODEL_ZOO.md, "The network's
joint as a prior of the triangulation".
"""

from __future__ import annotations

import numpy as np

from .triangulation import RigArrays, project_pixels

__all__ = ["view_noise_px", "with_prior"]

#: Joints with this many views measure the views' noise (two views always meet a joint's
#: reprojection; three disagree by their noise).
NOISE_VIEWS = 3


def view_noise_px(views: np.ndarray, residual_px: np.ndarray) -> np.ndarray:
    """``(N,)`` the views' noise of each pose, pixels: the median RMS reprojection residual of
    its joints that :data:`NOISE_VIEWS` or more views triangulated (``views``, ``residual_px``
    ``(N, J)``), where it has at least three of them, else the median over the frame's poses;
    NaN where the frame has no such joint."""
    measured = (views >= NOISE_VIEWS) & np.isfinite(residual_px)
    frame = float(np.median(residual_px[measured])) if measured.any() else np.nan
    own = np.array([np.median(r[m]) if m.sum() >= 3 else frame for r, m in zip(residual_px, measured)])
    return own.reshape(len(views))


def with_prior(cams: RigArrays, points: np.ndarray, used: np.ndarray, prior: np.ndarray, noise_px: np.ndarray,
               prior_mm: float) -> np.ndarray:
    """The triangulated ``points`` ``(M, 3)`` moved towards their ``prior`` ``(M, 3)`` (see the
    module docstring): ``used`` ``(M, V)`` the views each was triangulated from, ``noise_px``
    ``(M,)`` those views' noise (NaN or 0: the point is kept), ``prior_mm`` the prior's standard
    deviation per axis."""
    points = np.asarray(points, dtype=np.float64)
    out = points.copy()
    fuse = np.isfinite(noise_px) & (noise_px > 0) & np.isfinite(points).all(axis=1) & np.isfinite(prior).all(axis=1)
    if not fuse.any():
        return out
    x, p, u = points[fuse], prior[fuse], used[fuse].astype(np.float64)
    # the projection's Jacobian by central differences (1 mm: the lens model is smooth there)
    step = 1.0
    deltas = np.concatenate([np.eye(3), -np.eye(3)]) * step                            # (6, 3)
    moved, _ = project_pixels(cams, (x[None] + deltas[:, None]).reshape(-1, 3))      # one call: (6 M, V, 2)
    moved = moved.reshape(6, len(x), cams.num_views, 2)
    jac = np.moveaxis((moved[:3] - moved[3:]) / (2 * step), 0, -1)                    # (M, V, 2, 3)
    jac = np.where(u[..., None, None] > 0, jac, 0.0)  # an unused view may be behind its camera (NaN)
    info = np.einsum("mvia,mvib,mv->mab", jac, jac, u) / noise_px[fuse, None, None] ** 2
    precision = np.eye(3) / prior_mm ** 2
    shift = np.linalg.solve(info + precision, ((p - x) @ precision)[..., None])[..., 0]
    out[fuse] = x + shift
    return out
