"""The Rust kernels of the refinement stage (``_core.project_pixels``, ``undistort_pixels``,
``triangulate_points``, ``heatmap_peaks``, behind :mod:`fastervoxelpose.refine`) against the
vectorised numpy implementation they replaced, kept here as the slow reference: equal within
1e-6 mm (points) and 1e-9 px (pixels), with the same views used, on the Shelf, Panoptic and
Pose2Sim rigs (the last two with lens distortion), with outlier views, missing views and
heatmaps that hold several people."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose import CameraRig, HeatmapGeometry
from fastervoxelpose.heatmap_render import render_heatmaps
from fastervoxelpose.refine import KeypointEvidence
from fastervoxelpose.refine.association import (HeatmapEvidence, _pair_distances, flip_pairs, heatmap_observations,
                                                keypoint_costs, pose_pixels, pose_sizes)
from fastervoxelpose.refine.triangulation import RigArrays, project_pixels, triangulate, undistort_pixels
from fastervoxelpose.rig_formats import load_rig
from fastervoxelpose.training.data import resolve_rig

PACKAGE_DATA = Path(str(resources.files("fastervoxelpose").joinpath("data")))
RIGS = ["shelf", "panoptic", "pose2sim"]
CENTRES = {"shelf": [0, 0, 900], "panoptic": [0, 0, 900], "pose2sim": [-900, 0, 900]}


def load(name: str) -> CameraRig:
    if name == "pose2sim":
        return load_rig(PACKAGE_DATA / "demo" / "pose2sim" / "Calib_qualisys.toml")
    return resolve_rig(f"builtin:{name}")


# --- the numpy reference (the implementation before the Rust kernels) ---------------------------
def ref_distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    k1, k2, p1, p2, k3 = (dist[:, i] for i in range(5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=-1)


def ref_undistort(cams: RigArrays, pixels: np.ndarray) -> np.ndarray:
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
    cam = np.matmul(points[:, None, None, :] - cams.centre[None, :, None, :], cams.R.transpose(0, 2, 1)[None])[:, :, 0]
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = cam[..., :2] / z[..., None]
    return ref_distort(xy, cams.dist) * cams.focal + cams.principal, z


def ref_solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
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
    px, z = ref_project(cams, np.nan_to_num(X))
    r = np.linalg.norm(px - pixels, axis=-1)
    return np.where(observed & (z > 0) & np.isfinite(X[:, :1]), r, np.nan)


def ref_leave_one_out(cams: RigArrays, xy: np.ndarray, w: np.ndarray, pixels: np.ndarray, steps: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    """points, used, residual_px, rms_px."""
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
    det = np.where(evidence.scores[..., None] > 0, evidence.pixels, np.nan)   # (V, P, J, 2)
    p = np.where(front[..., None], proj, np.nan)[:, :, None]                   # (K, V, 1, J, 2)
    d, _ = _pair_distances(p, det[None], pairs)                                # (K, V, P, J)
    size = pose_sizes(proj, front)[:, :, None]                                 # (K, V, 1)
    shared = np.isfinite(d).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        med = np.nanmedian(np.where(shared[..., None] > 0, d, 0.0), axis=-1) / size
    return np.where((shared >= min_joints) & (size > 0), med, np.inf)


# --- scenes -------------------------------------------------------------------------------------
def observations(rig: CameraRig, centre: list[float], rng: np.random.Generator, n: int = 300
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points in the rig's space seen with 1.5 px noise, some views missing (NaN pixel, weight 0,
    or a NaN weight), a fifth with one view 40-120 px off (an outlier), a few with a view behind
    the camera's back (a wild pixel)."""
    points = np.asarray(centre, float) + rng.uniform(-900, 900, (n, 3))
    pixels, ok = rig.project(points)
    pixels, ok = pixels.transpose(1, 0, 2).copy(), ok.T
    pixels += rng.normal(0, 1.5, pixels.shape)
    weights = np.where(ok, rng.uniform(0.3, 1.0, ok.shape), 0.0)
    weights[rng.random(ok.shape) < 0.1] = 0.0
    pixels[rng.random(ok.shape) < 0.05] = np.nan
    weights[rng.random(ok.shape) < 0.02] = np.nan
    outlier = rng.random(n) < 0.2
    view = rng.integers(0, len(rig), n)
    pixels[outlier, view[outlier]] += rng.uniform(40, 120, (outlier.sum(), 2)) * rng.choice([-1, 1], (outlier.sum(), 2))
    return points, pixels, weights


@pytest.fixture(scope="module", params=RIGS)
def named_rig(request: pytest.FixtureRequest) -> tuple[str, CameraRig]:
    return request.param, load(request.param)


def test_projection_and_undistortion_equal_the_reference(named_rig: tuple[str, CameraRig],
                                                         rng: np.random.Generator) -> None:
    name, rig = named_rig
    cams = RigArrays.from_rig(rig)
    points = np.asarray(CENTRES[name], float) + rng.uniform(-3000, 3000, (200, 3))
    points[:3] = [cam.centre for cam in rig][:3]                      # on a camera: z = 0
    ours, z = project_pixels(cams, points)
    ref, ref_z = ref_project(cams, points)
    np.testing.assert_array_equal(np.isfinite(ours), np.isfinite(ref))
    np.testing.assert_allclose(ours, ref, atol=1e-9, rtol=1e-12)
    np.testing.assert_allclose(z, ref_z, atol=1e-9)
    W, H = rig[0].image_size
    pixels = rng.uniform([0, 0], [W, H], (100, len(rig), 2))
    pixels[5, 1, 0] = np.nan
    np.testing.assert_allclose(undistort_pixels(cams, pixels), ref_undistort(cams, pixels), atol=1e-12)


@pytest.mark.parametrize("steps", [1, 3])
def test_triangulation_equals_the_reference(named_rig: tuple[str, CameraRig], steps: int,
                                            rng: np.random.Generator) -> None:
    name, rig = named_rig
    cams = RigArrays.from_rig(rig)
    _, pixels, weights = observations(rig, CENTRES[name], rng)
    gate = rng.uniform(3.0, 12.0, weights.shape)
    ours = triangulate(cams, pixels, weights, gate, steps)
    points, used, residual, rms = ref_triangulate(cams, pixels, weights, gate, steps)
    assert used.any(axis=1).mean() > 0.5 and (~used & (np.nan_to_num(weights) > 0)).any(), "a scene with work"
    np.testing.assert_array_equal(ours.used, used)
    np.testing.assert_array_equal(np.isnan(ours.points), np.isnan(points))
    np.testing.assert_allclose(ours.points, points, atol=1e-6, rtol=0)          # mm
    np.testing.assert_allclose(ours.residual_px, residual, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ours.rms_px, rms, atol=1e-9, rtol=0)


def test_triangulation_checks_its_arguments(named_rig: tuple[str, CameraRig]) -> None:
    rig = named_rig[1]
    cams = RigArrays.from_rig(rig)
    V = len(rig)
    with pytest.raises(ValueError, match="pixels"):
        triangulate(cams, np.zeros((4, V + 1, 2)), np.ones((4, V + 1)), 5.0)
    with pytest.raises(ValueError, match="weights"):
        triangulate(cams, np.zeros((4, V, 2)), np.ones((3, V)), 5.0)
    empty = triangulate(cams, np.zeros((0, V, 2)), np.zeros((0, V)), 5.0)
    assert empty.points.shape == (0, 3) and empty.used.shape == (0, V)


def test_heatmap_peaks_equal_the_reference(rng: np.random.Generator) -> None:
    """Five people in the Shelf rig's heatmaps (some crossing each other's windows), the network's
    poses 60 mm off; windows from 2 to 25 heatmap pixels; a few joints off the image."""
    rig = resolve_rig("builtin:shelf")
    cams = RigArrays.from_rig(rig)
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    truth = np.array([0.0, 0, 900]) + rng.uniform(-1200, 1200, (5, 1, 3)) + rng.uniform(-400, 400, (5, 17, 3))
    views = []
    for cam in rig:
        px, ok = cam.project(truth.reshape(-1, 3))
        views.append(np.where(ok[:, None], px, np.nan).reshape(5, 17, 2))
    heatmaps = render_heatmaps(views, [geometry] * len(rig))
    heatmaps += rng.uniform(0, 0.05, heatmaps.shape).astype(np.float32)           # background clutter
    evidence = HeatmapEvidence(heatmaps, geometry, peak_offset=0.5)
    poses = truth + rng.normal(0, 35, truth.shape)
    poses[0, :3] += 4000                                                        # off the images
    proj, front, depth = pose_pixels(cams, poses)
    for window_mm, max_window in ((150.0, 10), (375.0, 25), (20.0, 2)):
        obs = heatmap_observations(proj, front, depth, cams, evidence, 0.15, window_mm, max_window)
        pixels, weights, keys = ref_heatmap_observations(proj, front, depth, cams, evidence, 0.15, window_mm,
                                                         max_window)
        assert (keys >= 0).mean() > 0.3
        np.testing.assert_array_equal(obs.keys, keys)
        np.testing.assert_array_equal(obs.weights, weights)
        np.testing.assert_allclose(obs.pixels, pixels, atol=1e-9, rtol=0)


@pytest.mark.parametrize("min_joints", [0, 4])
def test_keypoint_costs_equal_the_reference(min_joints: int, rng: np.random.Generator) -> None:
    """Eight people and the network's poses of six of them, 2D people with swapped legs or arms,
    missing joints, false positives and fewer people in some views; poses partly behind a camera."""
    rig = resolve_rig("builtin:shelf")
    cams = RigArrays.from_rig(rig)
    truth = np.array([0.0, 0, 900]) + rng.uniform(-1500, 1500, (8, 1, 3)) + rng.uniform(-500, 500, (8, 17, 3))
    views = []
    for v, cam in enumerate(rig):
        px, ok = cam.project(truth.reshape(-1, 3))
        det = np.concatenate([np.where(ok[:, None], px, 0.0), ok[:, None] * rng.uniform(0.2, 1, (len(ok), 1))],
                             axis=1).reshape(8, 17, 3)
        det[..., :2] += rng.normal(0, 3, det[..., :2].shape)
        det[rng.random((8, 17)) < 0.15, 2] = 0.0
        det[1, [11, 12, 13, 14, 15, 16]] = det[1, [12, 11, 14, 13, 16, 15]]     # legs swapped
        det[2, [5, 6]] = det[2, [6, 5]]                                           # shoulders swapped
        views.append(det[: 8 - v % 3])
    evidence = KeypointEvidence.from_detections(views, "coco17", "coco17")
    poses = truth[:6] + rng.normal(0, 40, truth[:6].shape)
    poses[5, :4] = rig[0].centre + [0, 0, 0.0]                                    # at a camera: behind it
    proj, front, _ = pose_pixels(cams, poses)
    pairs = flip_pairs("coco17")
    ours = keypoint_costs(proj, front, evidence, pairs, min_joints)
    ref = ref_keypoint_costs(proj, front, evidence, pairs, min_joints)
    assert np.isfinite(ref).mean() > 0.5 and (np.isinf(ref).any() or min_joints == 0)
    np.testing.assert_array_equal(np.isinf(ours), np.isinf(ref))
    np.testing.assert_allclose(ours, ref, atol=1e-12, rtol=1e-12)
    with pytest.raises(ValueError, match="pairs"):
        keypoint_costs(proj, front, evidence, np.array([[0, 99, 0]]), min_joints)
