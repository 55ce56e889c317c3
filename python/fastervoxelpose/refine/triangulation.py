"""Multi-view triangulation of 2D observations: undistortion, confidence-weighted DLT, then
Gauss-Newton on the reprojection error, robust to one outlier view.

Every function works on a batch of ``N`` points seen by the ``V`` cameras of a rig at once
(numpy, vectorised over points and views). An observation is a pixel in the original image
(distorted, as a 2D detector reports it) with a weight (its confidence, 0 = not observed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.cameras import CameraRig

__all__ = ["RigArrays", "Triangulation", "undistort_pixels", "triangulate"]

#: Fixed-point iterations of :func:`undistort_pixels` (OpenCV uses 5; 20 reach 1e-6 px on the
#: Pose2Sim and Panoptic lenses).
_UNDISTORT_ITERATIONS = 20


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


def _distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised ``(..., V, 2)`` -> distorted normalised coordinates (OpenCV k1 k2 p1 p2 k3)."""
    k1, k2, p1, p2, k3 = (dist[:, i] for i in range(5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=-1)


def undistort_pixels(cams: RigArrays, pixels: np.ndarray) -> np.ndarray:
    """Pixels ``(N, V, 2)`` (view ``v`` in camera ``v``) -> undistorted normalised image
    coordinates ``(N, V, 2)`` (``x_cam / z``), by OpenCV's fixed-point iteration (until it moves
    less than 1e-12, at most 20 times). NaN stays NaN."""
    d = (pixels - cams.principal) / cams.focal
    if not np.any(cams.dist):
        return d
    ok = np.isfinite(d).all(axis=-1)
    n, v = np.nonzero(ok)
    k1, k2, p1, p2, k3 = (cams.dist[v, i] for i in range(5))
    x0, y0 = d[n, v, 0], d[n, v, 1]
    x, y = x0.copy(), y0.copy()
    for _ in range(_UNDISTORT_ITERATIONS):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        nx = (x0 - 2 * p1 * x * y - p2 * (r2 + 2 * x * x)) / radial
        ny = (y0 - p1 * (r2 + 2 * y * y) - 2 * p2 * x * y) / radial
        moved = max(float(np.abs(nx - x).max(initial=0.0)), float(np.abs(ny - y).max(initial=0.0)))
        x, y = nx, ny
        if moved < 1e-12:
            break
    out = np.full(d.shape, np.nan)
    out[n, v, 0], out[n, v, 1] = x, y
    return out


def project_pixels(cams: RigArrays, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(N, 3)`` -> pixels ``(N, V, 2)`` through every camera (with distortion) and
    depth ``(N, V)`` (the camera z; a pixel is meaningful only where it is > 0)."""
    cam = np.matmul(points[:, None, None, :] - cams.centre[None, :, None, :], cams.R.transpose(0, 2, 1)[None])[:, :, 0]
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = cam[..., :2] / z[..., None]
    return _distort(xy, cams.dist) * cams.focal + cams.principal, z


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


def _dlt(cams: RigArrays, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted linear triangulation: per observation the two rows ``(x r3 - r1) . (X - C) = 0``,
    ``(y r3 - r2) . (X - C) = 0``; the normal equations solved per point. NaN where singular."""
    R = cams.R
    a = xy[..., :, None] * R[None, :, 2, None, :] - R[None, :, :2, :]      # (N, V, 2, 3)
    N, V = w.shape
    a = np.where(w[..., None, None] > 0, a, 0.0).reshape(N, 2 * V, 3)
    aw = a * np.repeat(w, 2, axis=1)[..., None]
    M = np.matmul(aw.transpose(0, 2, 1), a)
    ac = (a * np.repeat(cams.centre, 2, axis=0)[None]).sum(axis=-1)        # (N, 2V): a . C_v
    b = (aw * ac[..., None]).sum(axis=1)
    return _solve(M, b)


def _solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``M x = b`` per point for symmetric positive semi-definite 3x3 ``M`` by the adjugate; NaN
    where ``M`` is near singular (``det M < 1e-12 (trace M / 3)^3``: rays within a fraction of a
    degree of parallel, or one view)."""
    a, b_, c = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
    d, e, f = M[:, 1, 1], M[:, 1, 2], M[:, 2, 2]
    adj = np.stack([d * f - e * e, c * e - b_ * f, b_ * e - c * d,
                    a * f - c * c, b_ * c - a * e, a * d - b_ * b_], axis=1)
    det = a * adj[:, 0] + b_ * adj[:, 1] + c * adj[:, 2]
    scale = ((a + d + f) / 3) ** 3
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = np.isfinite(det) & (det > 1e-12 * scale) & (scale > 0)
        inv = adj / np.where(ok, det, np.nan)[:, None]
    x0 = inv[:, 0] * b[:, 0] + inv[:, 1] * b[:, 1] + inv[:, 2] * b[:, 2]
    x1 = inv[:, 1] * b[:, 0] + inv[:, 3] * b[:, 1] + inv[:, 4] * b[:, 2]
    x2 = inv[:, 2] * b[:, 0] + inv[:, 4] * b[:, 1] + inv[:, 5] * b[:, 2]
    return np.stack([x0, x1, x2], axis=1)


def _gauss_newton(cams: RigArrays, X: np.ndarray, xy: np.ndarray, w: np.ndarray, steps: int) -> np.ndarray:
    """``steps`` Gauss-Newton steps on the weighted squared reprojection error in undistorted
    normalised coordinates scaled by the focal lengths (pixels, up to the lens distortion)."""
    R = cams.R
    f = cams.focal
    N, V = w.shape
    w2 = np.repeat(w, 2, axis=1)                                                # (N, 2V)
    for _ in range(steps):
        p = np.matmul(X[:, None, None, :] - cams.centre[None, :, None, :], R.transpose(0, 2, 1)[None])[:, :, 0]
        z = p[..., 2]
        ok = (w > 0) & (z > 1e-6)
        zs = np.where(ok, z, 1.0)
        u = p[..., :2] / zs[..., None]
        e = np.where(ok[..., None], (xy - u) * f, 0.0).reshape(N, 2 * V)       # (N, 2V)
        # d(p_x / p_z)/dX = (r1 - u r3) / p_z, likewise for y
        J = (R[None, :, :2, :] - u[..., :, None] * R[None, :, 2, None, :]) * (f[None, :, :, None] / zs[..., None, None])
        J = np.where(ok[..., None, None], J, 0.0).reshape(N, 2 * V, 3)
        Jw = J * w2[..., None]
        step = _solve(np.matmul(Jw.transpose(0, 2, 1), J), (Jw * e[..., None]).sum(axis=1))
        X = np.where(np.isfinite(step), X + np.nan_to_num(step), X)
    return X


def _residuals(cams: RigArrays, X: np.ndarray, pixels: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """True reprojection error (with distortion) in pixels ``(N, V)``; NaN where not observed or
    behind the camera."""
    px, z = project_pixels(cams, np.nan_to_num(X))
    r = np.linalg.norm(px - pixels, axis=-1)
    return np.where(observed & (z > 0) & np.isfinite(X[:, :1]), r, np.nan)


def _leave_one_out(cams: RigArrays, xy: np.ndarray, w: np.ndarray, pixels: np.ndarray, steps: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For ``n`` points, the solution without the one view whose removal fits the remaining views
    best: points ``(n, 3)``, weights ``(n, V)`` (that view's set to 0), residuals ``(n, V)`` over
    the remaining views; a point that no subset solves gets NaN and weights 0."""
    n, V = w.shape
    w2 = np.repeat(w[:, None, :], V, axis=1)                                  # (n, view left out, V)
    w2[:, np.arange(V), np.arange(V)] = 0.0
    w2 = w2.reshape(n * V, V)
    xy2 = np.repeat(xy[:, None], V, axis=1).reshape(n * V, V, 2)
    X2 = _gauss_newton(cams, _dlt(cams, xy2, w2), xy2, w2, steps)
    res2 = _residuals(cams, X2, np.repeat(pixels[:, None], V, axis=1).reshape(n * V, V, 2), w2 > 0)
    worst = np.where(np.isfinite(res2), res2, -np.inf).max(axis=1).reshape(n, V)
    score = np.where((w > 0) & np.isfinite(X2).all(axis=1).reshape(n, V), worst, np.inf)
    pick = np.arange(n) * V + np.argmin(score, axis=1)
    X, w, res = X2[pick], w2[pick], res2[pick]
    hopeless = ~np.isfinite(score.min(axis=1))  # no subset solves: the point is given up (ends the loop)
    X[hopeless], w[hopeless], res[hopeless] = np.nan, 0.0, np.nan
    return X, w, res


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
    pixels = np.asarray(pixels, dtype=np.float64)
    N, V = pixels.shape[:2]
    if V != cams.num_views:
        raise ValueError(f"pixels: expected (N, {cams.num_views}, 2) for the rig's views, got {pixels.shape}")
    observed = (np.asarray(weights) > 0) & np.isfinite(pixels).all(axis=-1)
    w = np.where(observed, weights, 0.0)
    gate = np.broadcast_to(np.asarray(agree_px, dtype=np.float64), (N, V))
    xy = np.nan_to_num(undistort_pixels(cams, pixels))
    X = _gauss_newton(cams, _dlt(cams, xy, w), xy, w, steps)
    res = _residuals(cams, X, pixels, observed)
    # outlier views: where the views disagree, leave each observed view out in turn and keep the
    # solution whose worst remaining view is the best (the worst view of the first solution need
    # not be the outlier: least squares spreads its error over the others); again while they
    # disagree and three or more views remain
    while True:
        count = (w > 0).sum(axis=1)
        redo = np.flatnonzero((count >= 3) & np.where(w > 0, res > gate, False).any(axis=1))
        if not redo.size:
            break
        X[redo], w[redo], res[redo] = _leave_one_out(cams, xy[redo], w[redo], pixels[redo], steps)
    used = (w > 0) & np.isfinite(res)
    res = _residuals(cams, X, pixels, observed)  # every observed view, the left-out ones too
    _, z = project_pixels(cams, np.nan_to_num(X))
    disagree = np.where(used, res > gate, False).any(axis=1)
    bad = (used.sum(axis=1) < 2) | disagree | ~np.isfinite(X).all(axis=1) | np.where(used, z <= 0, False).any(axis=1)
    X[bad] = np.nan
    used[bad] = False
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.where(used, np.nan_to_num(res) ** 2, 0.0).sum(axis=1) / np.maximum(used.sum(axis=1), 1))
    rms[bad] = np.nan
    return Triangulation(X, used, res, rms)
