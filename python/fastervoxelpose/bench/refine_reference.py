"""The refinement stage's kernels as they were in numpy before the Rust core (``_core.project_pixels``,
``undistort_pixels``, ``triangulate_points``, ``heatmap_peaks``, ``keypoint_costs``): the slow,
vectorised reference that ``tests/test_refine_kernels.py`` holds the Rust kernels to (within 1e-6
mm), and the baseline of ``fastervoxelpose bench refine --reference`` (:func:`numpy_kernels` runs
a :class:`~fastervoxelpose.refine.Refiner` on them).

Each function has the signature and the result of the one it stands for in
:mod:`fastervoxelpose.refine.triangulation` / :mod:`fastervoxelpose.refine.association`
(:func:`ref_triangulate` returns the :class:`~fastervoxelpose.refine.triangulation.Triangulation`
fields as a tuple).
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import numpy as np

from .. import refine
from ..refine.association import (HeatmapEvidence, KeypointEvidence, Observations, _pair_distances, pose_sizes)
from ..refine.triangulation import RigArrays, Triangulation

__all__ = ["ref_project", "ref_undistort", "ref_triangulate", "ref_keypoint_costs", "ref_heatmap_observations",
           "ref_pose_pixels", "numpy_kernels"]


def ref_distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised ``(..., V, 2)`` -> distorted normalised coordinates (OpenCV k1 k2 p1 p2 k3)."""
    k1, k2, p1, p2, k3 = (dist[:, i] for i in range(5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=-1)


def ref_undistort(cams: RigArrays, pixels: np.ndarray) -> np.ndarray:
    """:func:`~fastervoxelpose.refine.triangulation.undistort_pixels` (a global stop: until no point moves 1e-12)."""
    d = (pixels - cams.principal) / cams.focal
    if not np.any(cams.dist):
        return d
    ok = np.isfinite(d).all(axis=-1)
    n, v = np.nonzero(ok)
    k1, k2, p1, p2, k3 = (cams.dist[v, i] for i in range(5))
    x0, y0 = d[n, v, 0], d[n, v, 1]
    x, y = x0.copy(), y0.copy()
    for _ in range(20):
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


def ref_project(cams: RigArrays, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~fastervoxelpose.refine.triangulation.project_pixels`."""
    cam = np.matmul(points[:, None, None, :] - cams.centre[None, :, None, :], cams.R.transpose(0, 2, 1)[None])[:, :, 0]
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = cam[..., :2] / z[..., None]
    return ref_distort(xy, cams.dist) * cams.focal + cams.principal, z


def ref_solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``M x = b`` per point for symmetric 3x3 ``M`` by the adjugate; NaN where near singular."""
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


def ref_dlt(cams: RigArrays, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted linear triangulation (the normal equations of the DLT rows)."""
    R = cams.R
    a = xy[..., :, None] * R[None, :, 2, None, :] - R[None, :, :2, :]
    N, V = w.shape
    a = np.where(w[..., None, None] > 0, a, 0.0).reshape(N, 2 * V, 3)
    aw = a * np.repeat(w, 2, axis=1)[..., None]
    M = np.matmul(aw.transpose(0, 2, 1), a)
    ac = (a * np.repeat(cams.centre, 2, axis=0)[None]).sum(axis=-1)
    b = (aw * ac[..., None]).sum(axis=1)
    return ref_solve(M, b)


def ref_gauss_newton(cams: RigArrays, X: np.ndarray, xy: np.ndarray, w: np.ndarray, steps: int) -> np.ndarray:
    """``steps`` Gauss-Newton steps on the weighted reprojection error (normalised x focal)."""
    R, f = cams.R, cams.focal
    N, V = w.shape
    w2 = np.repeat(w, 2, axis=1)
    for _ in range(steps):
        p = np.matmul(X[:, None, None, :] - cams.centre[None, :, None, :], R.transpose(0, 2, 1)[None])[:, :, 0]
        z = p[..., 2]
        ok = (w > 0) & (z > 1e-6)
        zs = np.where(ok, z, 1.0)
        u = p[..., :2] / zs[..., None]
        e = np.where(ok[..., None], (xy - u) * f, 0.0).reshape(N, 2 * V)
        J = (R[None, :, :2, :] - u[..., :, None] * R[None, :, 2, None, :]) * (f[None, :, :, None] / zs[..., None, None])
        J = np.where(ok[..., None, None], J, 0.0).reshape(N, 2 * V, 3)
        Jw = J * w2[..., None]
        step = ref_solve(np.matmul(Jw.transpose(0, 2, 1), J), (Jw * e[..., None]).sum(axis=1))
        X = np.where(np.isfinite(step), X + np.nan_to_num(step), X)
    return X


def ref_residuals(cams: RigArrays, X: np.ndarray, pixels: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Reprojection error with distortion ``(N, V)`` px; NaN where not observed or behind."""
    px, z = ref_project(cams, np.nan_to_num(X))
    r = np.linalg.norm(px - pixels, axis=-1)
    return np.where(observed & (z > 0) & np.isfinite(X[:, :1]), r, np.nan)


def ref_leave_one_out(cams: RigArrays, xy: np.ndarray, w: np.ndarray, pixels: np.ndarray, steps: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Without the view whose removal fits the rest best: points, weights, residuals."""
    n, V = w.shape
    w2 = np.repeat(w[:, None, :], V, axis=1)
    w2[:, np.arange(V), np.arange(V)] = 0.0
    w2 = w2.reshape(n * V, V)
    xy2 = np.repeat(xy[:, None], V, axis=1).reshape(n * V, V, 2)
    X2 = ref_gauss_newton(cams, ref_dlt(cams, xy2, w2), xy2, w2, steps)
    res2 = ref_residuals(cams, X2, np.repeat(pixels[:, None], V, axis=1).reshape(n * V, V, 2), w2 > 0)
    worst = np.where(np.isfinite(res2), res2, -np.inf).max(axis=1).reshape(n, V)
    score = np.where((w > 0) & np.isfinite(X2).all(axis=1).reshape(n, V), worst, np.inf)
    pick = np.arange(n) * V + np.argmin(score, axis=1)
    X, w, res = X2[pick], w2[pick], res2[pick]
    hopeless = ~np.isfinite(score.min(axis=1))
    X[hopeless], w[hopeless], res[hopeless] = np.nan, 0.0, np.nan
    return X, w, res


def ref_triangulate(cams: RigArrays, pixels: np.ndarray, weights: np.ndarray, agree_px: np.ndarray | float,
                    steps: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~fastervoxelpose.refine.triangulation.triangulate`: points, used, residual_px, rms_px."""
    N, V = pixels.shape[:2]
    observed = (np.asarray(weights) > 0) & np.isfinite(pixels).all(axis=-1)
    w = np.where(observed, weights, 0.0)
    gate = np.broadcast_to(np.asarray(agree_px, dtype=np.float64), (N, V))
    xy = np.nan_to_num(ref_undistort(cams, pixels))
    X = ref_gauss_newton(cams, ref_dlt(cams, xy, w), xy, w, steps)
    res = ref_residuals(cams, X, pixels, observed)
    while True:
        count = (w > 0).sum(axis=1)
        redo = np.flatnonzero((count >= 3) & np.where(w > 0, res > gate, False).any(axis=1))
        if not redo.size:
            break
        X[redo], w[redo], res[redo] = ref_leave_one_out(cams, xy[redo], w[redo], pixels[redo], steps)
    used = (w > 0) & np.isfinite(res)
    res = ref_residuals(cams, X, pixels, observed)
    _, z = ref_project(cams, np.nan_to_num(X))
    disagree = np.where(used, res > gate, False).any(axis=1)
    bad = (used.sum(axis=1) < 2) | disagree | ~np.isfinite(X).all(axis=1) | np.where(used, z <= 0, False).any(axis=1)
    X[bad] = np.nan
    used[bad] = False
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.where(used, np.nan_to_num(res) ** 2, 0.0).sum(axis=1) / np.maximum(used.sum(axis=1), 1))
    rms[bad] = np.nan
    return X, used, res, rms


def ref_subpixel(hm: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """The parabola vertex through the logs of the peak and its neighbours, in float64."""
    V, H, W, J = hm.shape
    v = np.arange(V)[None, :, None]
    j = np.arange(J)[None, None, :]
    c = hm[v, py, px, j].astype(np.float64)
    out = []
    for axis, (n, pos) in enumerate(((W, px), (H, py))):
        lo = np.clip(pos - 1, 0, n - 1)
        hi = np.clip(pos + 1, 0, n - 1)
        a = (hm[v, py, lo, j] if axis == 0 else hm[v, lo, px, j]).astype(np.float64)
        b = (hm[v, py, hi, j] if axis == 0 else hm[v, hi, px, j]).astype(np.float64)
        ok = (pos > 0) & (pos < n - 1) & (a > 1e-6) & (b > 1e-6) & (c > 1e-6)
        with np.errstate(divide="ignore", invalid="ignore"):
            la, lb, lc = np.log(np.where(ok, a, 1.0)), np.log(np.where(ok, b, 1.0)), np.log(np.where(ok, c, 1.0))
            denom = la - 2 * lc + lb
            delta = np.where(ok & (denom < -1e-12), 0.5 * (la - lb) / np.where(denom < -1e-12, denom, -1.0), 0.0)
        out.append(np.clip(delta, -0.5, 0.5))
    return np.stack(out, axis=-1)


def ref_heatmap_observations(proj: np.ndarray, front: np.ndarray, depth: np.ndarray, cams: RigArrays,
                             evidence: HeatmapEvidence, min_peak: float, window_mm: float, max_window: int
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """pixels, weights, keys of :func:`heatmap_observations`, every window at once."""
    hm = np.asarray(evidence.heatmaps)
    V, H, W, J = hm.shape
    K = proj.shape[0]
    geos = evidence.geometries()
    hp = np.stack([geos[v].image_to_heatmap_points(proj[:, v].reshape(-1, 2)).reshape(K, J, 2) for v in range(V)],
                  axis=1)
    inside = front & np.isfinite(hp).all(axis=-1) & (hp[..., 0] > -0.5) & (hp[..., 0] < W - 0.5) \
        & (hp[..., 1] > -0.5) & (hp[..., 1] < H - 0.5)
    scale = np.array([abs(float(g.image_to_heatmap[0, 0])) for g in geos])
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = cams.focal[:, 0][None, :, None] * scale[None, :, None] * window_mm / np.where(front, depth, np.inf)
    radius = np.clip(np.round(np.nan_to_num(reach)), 2, max_window).astype(np.int64)
    r = int(max_window) + 1
    offsets = np.arange(-r, r + 1)
    S = 2 * r + 1
    centre = np.where(inside[..., None], np.round(np.nan_to_num(hp)), -10 * r).astype(np.int64)
    xs = centre[..., 0, None] + offsets
    ys = centre[..., 1, None] + offsets
    in_win = np.abs(offsets) <= radius[..., None] + 1
    okx = in_win & (xs >= 0) & (xs < W)
    oky = in_win & (ys >= 0) & (ys < H)
    vidx = np.arange(V)[None, :, None, None, None]
    jidx = np.arange(J)[None, None, :, None, None]
    vals = hm[vidx, np.clip(ys, 0, H - 1)[..., :, None], np.clip(xs, 0, W - 1)[..., None, :], jidx]
    vals = np.where(oky[..., :, None] & okx[..., None, :], vals, -1.0)
    padded = np.pad(vals, [(0, 0)] * 3 + [(1, 1), (1, 1)], constant_values=-1.0)
    peak_mask = vals >= min_peak
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if dy != 1 or dx != 1:
                peak_mask &= vals >= padded[..., dy:dy + S, dx:dx + S]
    core = (np.abs(offsets) <= radius[..., None])
    peak_mask &= core[..., :, None] & core[..., None, :] & (vals > -1.0)
    d2 = (xs - hp[..., 0, None])[..., None, :] ** 2 + (ys - hp[..., 1, None])[..., :, None] ** 2
    d2 = np.where(peak_mask, d2, np.inf).reshape(K, V, J, S * S)
    flat = d2.argmin(axis=-1)
    found = np.isfinite(np.take_along_axis(d2, flat[..., None], axis=-1)[..., 0])
    iy, ix = flat // S, flat % S
    peak = np.take_along_axis(vals.reshape(K, V, J, S * S), flat[..., None], axis=-1)[..., 0]
    py = np.take_along_axis(ys, iy[..., None], axis=-1)[..., 0]
    px = np.take_along_axis(xs, ix[..., None], axis=-1)[..., 0]
    good = inside & found
    sub = ref_subpixel(hm, np.clip(px, 0, W - 1), np.clip(py, 0, H - 1))
    coords = np.stack([px, py], axis=-1) + sub + evidence.peak_offset
    pixels = np.stack([geos[v].heatmap_to_image_points(coords[:, v].reshape(-1, 2)).reshape(K, J, 2)
                       for v in range(V)], axis=1)
    keys = ((np.arange(V)[None, :, None] * H + py) * W + px) * J + np.arange(J)[None, None, :]
    return (np.where(good[..., None], pixels, np.nan), np.where(good, peak, 0.0),
            np.where(good, keys, -1).astype(np.int64))


def ref_keypoint_costs(proj: np.ndarray, front: np.ndarray, evidence: KeypointEvidence, pairs: np.ndarray,
                       min_joints: int) -> np.ndarray:
    """:func:`~fastervoxelpose.refine.association.keypoint_costs`."""
    det = np.where(evidence.scores[..., None] > 0, evidence.pixels, np.nan)   # (V, P, J, 2)
    p = np.where(front[..., None], proj, np.nan)[:, :, None]                   # (K, V, 1, J, 2)
    d, _ = _pair_distances(p, det[None], pairs)                                # (K, V, P, J)
    size = pose_sizes(proj, front)[:, :, None]                                 # (K, V, 1)
    shared = np.isfinite(d).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        med = np.nanmedian(np.where(shared[..., None] > 0, d, 0.0), axis=-1) / size
    return np.where((shared >= min_joints) & (size > 0), med, np.inf)


def ref_pose_pixels(cams: RigArrays, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`fastervoxelpose.refine.association.pose_pixels` on :func:`ref_project`."""
    K, J, _ = poses.shape
    px, z = ref_project(cams, poses.reshape(-1, 3))
    px = px.reshape(K, J, -1, 2).transpose(0, 2, 1, 3)
    depth = z.reshape(K, J, -1).transpose(0, 2, 1)
    front = (depth > 0) & np.isfinite(px).all(axis=-1)
    return px, front, depth


def _triangulation(cams: RigArrays, pixels: np.ndarray, weights: np.ndarray, agree_px: np.ndarray | float,
                   steps: int = 3) -> Triangulation:
    return Triangulation(*ref_triangulate(cams, np.asarray(pixels, dtype=np.float64), weights, agree_px, steps))


def _heatmap_observations(*args: object) -> Observations:
    return Observations(*ref_heatmap_observations(*args))  # type: ignore[arg-type]


@contextlib.contextmanager
def numpy_kernels() -> Iterator[None]:
    """Within the block, :class:`~fastervoxelpose.refine.Refiner` runs on the numpy kernels above
    (the names it calls are swapped in :mod:`fastervoxelpose.refine` and put back after)."""
    swapped = {"pose_pixels": ref_pose_pixels, "keypoint_costs": ref_keypoint_costs,
               "heatmap_observations": _heatmap_observations, "triangulate": _triangulation}
    saved = {name: getattr(refine, name) for name in swapped}
    try:
        for name, function in swapped.items():
            setattr(refine, name, function)
        yield
    finally:
        for name, function in saved.items():
            setattr(refine, name, function)
