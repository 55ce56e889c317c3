"""The plain ``grid_sample`` implementation of the volume geometry: the GPU path, and the
reference the Rust core is tested against. Same semantics as the core: projection with OpenCV
distortion (points behind a camera or past the distortion fold are invalid), bilinear sampling
with zero padding and align-corners, mean or visibility-weighted aggregation, clamp to [0, 1]."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..core.cameras import CameraRig
from ..core.geometry import HeatmapGeometry
from ..core.space import Space

#: Normalised grid coordinate used for samples that must read only padding.
_OUTSIDE = -3.0


def monotonic_radius_squared(k1: float, k2: float, k3: float) -> float:
    """Smallest positive root of d/dr[r (1 + k1 r^2 + k2 r^4 + k3 r^6)] in s = r^2, i.e. of
    1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3; infinity when none lies below 1e4."""
    roots = np.roots([7 * k3, 5 * k2, 3 * k1, 1.0]) if any((k1, k2, k3)) else np.array([])
    real = roots[(np.abs(roots.imag) < 1e-9) & (roots.real > 0)].real
    real = real[real <= 1e4]
    return float(real.min()) if real.size else float("inf")


class TorchGeometry:
    """Per-view projection of world points to heatmap coordinates, in float64 torch."""

    def __init__(self, rig: CameraRig, views: list[HeatmapGeometry]):
        self.num_views = len(rig)
        self.heatmap_size = views[0].heatmap_size
        self.R = torch.tensor(np.stack([c.R for c in rig]), dtype=torch.float64)
        self.centre = torch.tensor(np.stack([c.centre for c in rig]), dtype=torch.float64)
        self.intrinsics = torch.tensor([[c.fx, c.fy, c.cx, c.cy] for c in rig], dtype=torch.float64)
        self.dist = torch.tensor(np.stack([c.dist for c in rig]), dtype=torch.float64)
        self.max_r2 = torch.tensor([monotonic_radius_squared(c.dist[0], c.dist[1], c.dist[4]) for c in rig],
                                   dtype=torch.float64)
        self.affine = torch.tensor(np.stack([v.image_to_heatmap for v in views]), dtype=torch.float64)
        self.image_size = torch.tensor([v.image_size for v in views], dtype=torch.float64)

    def land(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """World points ``(N, 3)`` float64 -> heatmap coords ``(V, N, 2)``, valid ``(V, N)`` (in
        front and inside the monotonic distortion), in-image ``(V, N)``."""
        dev = points.device
        R, C = self.R.to(dev), self.centre.to(dev)
        xc = torch.einsum("vij,vnj->vni", R, points[None] - C[:, None])
        z = xc[..., 2]
        front = z > 1e-6
        safe_z = torch.where(front, z, torch.ones_like(z))
        x, y = xc[..., 0] / safe_z, xc[..., 1] / safe_z
        r2 = x * x + y * y
        valid = front & (r2 <= self.max_r2.to(dev)[:, None])
        k1, k2, p1, p2, k3 = (self.dist.to(dev)[:, i, None] for i in range(5))
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
        fx, fy, cx, cy = (self.intrinsics.to(dev)[:, i, None] for i in range(4))
        u, v = fx * xd + cx, fy * yd + cy
        A = self.affine.to(dev)
        hx = A[:, 0, 0, None] * u + A[:, 0, 1, None] * v + A[:, 0, 2, None]
        hy = A[:, 1, 0, None] * u + A[:, 1, 1, None] * v + A[:, 1, 2, None]
        size = self.image_size.to(dev)
        in_image = valid & (u >= 0) & (v >= 0) & (u < size[:, 0, None]) & (v < size[:, 1, None])
        return torch.stack([hx, hy], dim=-1), valid, in_image

    def sampling_grid(self, points: torch.Tensor, aggregation: str) -> tuple[torch.Tensor, torch.Tensor]:
        """``grid_sample`` grid ``(V, 1, N, 2)`` and aggregation weights ``(V, N)`` for world points."""
        coords, valid, in_image = self.land(points)
        w, h = self.heatmap_size
        scale = torch.tensor([2.0 / (w - 1), 2.0 / (h - 1)], dtype=torch.float64, device=points.device)
        grid = (coords * scale - 1.0).clamp(_OUTSIDE, -_OUTSIDE)
        grid = torch.where(valid[..., None], grid, torch.full_like(grid, _OUTSIDE))
        if aggregation == "mean":
            weights = valid.to(torch.float64) / self.num_views
        else:
            count = in_image.sum(0, keepdim=True).clamp(min=1)
            weights = in_image.to(torch.float64) / count
        return grid[:, None], weights


def sample(heatmaps: torch.Tensor, grid: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Aggregated, clamped values ``(J, N)`` from ``(V, J, H, W)`` heatmaps."""
    samples = F.grid_sample(heatmaps, grid.to(heatmaps.dtype), mode="bilinear", padding_mode="zeros",
                            align_corners=True)[:, :, 0]
    return (samples * weights.to(heatmaps.dtype)[:, None]).sum(0).clamp(0.0, 1.0)


class TorchBackend:
    """Volume, bird's-eye map, columns and person planes with ``grid_sample``."""

    def __init__(self, rig: CameraRig, space: Space, views: list[HeatmapGeometry], aggregation: str):
        self.geometry = TorchGeometry(rig, views)
        self.space = space
        self.aggregation = aggregation
        self._space_grids: dict[torch.device, tuple[torch.Tensor, torch.Tensor]] = {}

    def _space_grid(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        if device not in self._space_grids:
            points = torch.from_numpy(self.space.voxel_centres().reshape(-1, 3)).to(device)
            grid, weights = self.geometry.sampling_grid(points, self.aggregation)
            self._space_grids[device] = (grid.float(), weights.float())
        return self._space_grids[device]

    def volume(self, heatmaps: torch.Tensor) -> torch.Tensor:
        grid, weights = self._space_grid(heatmaps.device)
        return sample(heatmaps, grid, weights).reshape(-1, *self.space.voxels)

    def bev(self, heatmaps: torch.Tensor) -> torch.Tensor:
        return self.volume(heatmaps).amax(dim=-1)

    def columns(self, heatmaps: torch.Tensor, cells: np.ndarray) -> torch.Tensor:
        """Samples only the columns' voxels (not the whole volume)."""
        nz = self.space.voxels[2]
        index = np.concatenate([np.repeat(cells, nz, axis=0), np.tile(np.arange(nz), len(cells))[:, None]], axis=1)
        points = torch.from_numpy(self.space.index_to_world(index)).to(heatmaps.device)
        grid, weights = self.geometry.sampling_grid(points, self.aggregation)
        values = sample(heatmaps, grid, weights).reshape(heatmaps.shape[1], len(cells), nz)  # (J, K, Z); K may be 0
        return values.permute(1, 0, 2).contiguous()

    def person_planes(self, heatmaps: torch.Tensor, centres: np.ndarray, box_sizes: np.ndarray, cube_size_mm: float,
                      cube_voxels: int, bounds: np.ndarray | None) -> tuple[torch.Tensor, np.ndarray, float]:
        n = cube_voxels
        spacing = cube_size_mm / (n - 1)
        joints = heatmaps.shape[1]
        planes = heatmaps.new_zeros((len(centres), 3, joints, n, n))
        origins = centres - cube_size_mm / 2
        for k, (origin, centre, box) in enumerate(zip(origins, centres, box_sizes)):
            ranges = kept_index_ranges(origin, centre, box, spacing, n, bounds)
            if ranges is None:
                continue
            axes = [torch.arange(lo, hi + 1, dtype=torch.float64) * spacing + origin[a]
                    for a, (lo, hi) in enumerate(ranges)]
            points = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3).to(heatmaps.device)
            grid, weights = self.geometry.sampling_grid(points, self.aggregation)
            values = sample(heatmaps, grid, weights).reshape(joints, *(len(a) for a in axes))
            cube = heatmaps.new_zeros((joints, n, n, n))
            (i0, i1), (j0, j1), (k0, k1) = ranges
            cube[:, i0:i1 + 1, j0:j1 + 1, k0:k1 + 1] = values
            planes[k, 0], planes[k, 1], planes[k, 2] = cube.amax(3), cube.amax(2), cube.amax(1)
        return planes, origins, spacing


def kept_index_ranges(origin: np.ndarray, centre: np.ndarray, box: np.ndarray, spacing: float, n: int,
                      bounds: np.ndarray | None) -> list[tuple[int, int]] | None:
    """Inclusive voxel-index ranges per axis of the cube voxels inside the box (x, y) and the
    bounds; None when nothing is kept."""
    ranges = []
    for axis in range(3):
        lo, hi = -np.inf, np.inf
        if axis < 2:
            lo, hi = centre[axis] - box[axis] / 2, centre[axis] + box[axis] / 2
        if bounds is not None:
            lo, hi = max(lo, bounds[0, axis]), min(hi, bounds[1, axis])
        tolerance = 1e-3 * spacing  # within 0.1% of a voxel of the boundary counts as inside
        first = max(np.ceil((lo - tolerance - origin[axis]) / spacing), 0.0)
        last = min(np.floor((hi + tolerance - origin[axis]) / spacing), n - 1.0)
        if first > last:
            return None
        ranges.append((int(first), int(last)))
    return ranges
