"""The slow, obvious numpy reference of the volume geometry that every kernel is tested against.

Written from the definitions, independently of both backends: OpenCV projection, zero-padded
align-corners bilinear sampling, mean / visibility-weighted aggregation, clamp, max-projections."""

from __future__ import annotations

import numpy as np

from fastervoxelpose import CameraRig, HeatmapGeometry, Space


def fold_radius_squared(dist: np.ndarray) -> float:
    """Smallest r^2 where the radial distortion stops growing with r (scanned densely)."""
    k1, k2, k3 = dist[0], dist[1], dist[4]
    s = np.linspace(0, 1e4, 2_000_001)
    slope = 1 + 3 * k1 * s + 5 * k2 * s**2 + 7 * k3 * s**3
    bad = np.flatnonzero(slope <= 0)
    if not bad.size:
        return np.inf
    lo, hi = s[bad[0] - 1], s[bad[0]]
    for _ in range(60):  # refine the bracket by bisection
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if 1 + 3 * k1 * mid + 5 * k2 * mid**2 + 7 * k3 * mid**3 > 0 else (lo, mid)
    return float(lo)


def project(R, centre, fx, fy, cx, cy, dist, points):
    """World points (N, 3) -> pixels (N, 2), valid (N,): in front and before the distortion fold."""
    xc = (points - centre) @ R.T
    z = xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = xc[:, 0] / z, xc[:, 1] / z
    r2 = x * x + y * y
    k1, k2, p1, p2, k3 = dist
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    valid = (z > 1e-6) & (r2 <= fold_radius_squared(np.asarray(dist)) * (1 + 1e-9))
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1), valid


def bilinear(image: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Zero-padded bilinear samples of (H, W, J) at heatmap coordinates (N, 2) -> (N, J)."""
    H, W, J = image.shape
    out = np.zeros((len(coords), J))
    x0 = np.floor(coords[:, 0]).astype(np.int64)
    y0 = np.floor(coords[:, 1]).astype(np.int64)
    fx, fy = coords[:, 0] - x0, coords[:, 1] - y0
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            xi, yi = x0 + dx, y0 + dy
            ok = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
            out[ok] += (wx * wy)[ok, None] * image[yi[ok], xi[ok]]
    return out


def sample_points(rig: CameraRig, views: list[HeatmapGeometry], heatmaps: np.ndarray, points: np.ndarray,
                  aggregation: str) -> np.ndarray:
    """Aggregated, clamped evidence (N, J) at world points from channel-last heatmaps (V, H, W, J)."""
    total = np.zeros((len(points), heatmaps.shape[-1]))
    count = np.zeros(len(points))
    for v, (cam, geo) in enumerate(zip(rig, views)):
        pixels, valid = project(cam.R, cam.centre, cam.fx, cam.fy, cam.cx, cam.cy, cam.dist, points)
        W, H = geo.image_size
        with np.errstate(invalid="ignore"):
            in_image = valid & (pixels[:, 0] >= 0) & (pixels[:, 0] < W) & (pixels[:, 1] >= 0) & (pixels[:, 1] < H)
        use = valid if aggregation == "mean" else in_image
        use &= np.all(np.abs(pixels) < 1e7, axis=1)  # far outside any heatmap anyway
        coords = geo.image_to_heatmap_points(np.where(use[:, None], pixels, -1e6))
        total += bilinear(heatmaps[v].astype(np.float64), coords) * use[:, None]
        count += use
    denominator = len(rig) if aggregation == "mean" else np.maximum(count, 1)[:, None]
    return np.clip(total / denominator, 0, 1)


def volume(rig, views, space: Space, heatmaps: np.ndarray, aggregation: str) -> np.ndarray:
    """(J, X, Y, Z)."""
    points = space.voxel_centres().reshape(-1, 3)
    values = sample_points(rig, views, heatmaps, points, aggregation)
    return values.T.reshape(-1, *space.voxels)


def person_planes(rig, views, heatmaps, centres, boxes, cube_size, n, aggregation, bounds=None):
    """(K, 3, J, N, N) by building each full cube, masking it and max-projecting."""
    d = cube_size / (n - 1)
    planes = []
    for centre, box in zip(centres, boxes):
        axes = [centre[a] - cube_size / 2 + np.arange(n) * d for a in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        values = sample_points(rig, views, heatmaps, grid, aggregation).T.reshape(-1, n, n, n)
        tol = 1e-3 * d
        keep = (np.abs(grid[:, 0] - centre[0]) <= box[0] / 2 + tol) & (np.abs(grid[:, 1] - centre[1]) <= box[1] / 2 + tol)
        if bounds is not None:
            keep &= np.all((grid >= bounds[0] - tol) & (grid <= bounds[1] + tol), axis=1)
        values = values * keep.reshape(n, n, n)
        planes.append(np.stack([values.max(3), values.max(2), values.max(1)]))
    return np.stack(planes) if planes else np.zeros((0, 3, heatmaps.shape[-1], n, n))
