"""Voxel spaces: a regular grid over an axis-aligned box of world space (mm)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .validation import as_float_array


@dataclass(frozen=True)
class Space:
    """A box of ``size_mm`` centred at ``center_mm`` with ``voxels`` grid points per axis.

    Voxel centres include both edges of the box, as the reference implementation places them:
    along axis ``a`` the centres are ``center - size/2 + i * size/(n - 1)`` for ``i = 0 .. n-1``,
    so the spacing is ``size / (n - 1)`` (not ``size / n``) and the first and last centres lie on
    the box's faces. Example: 8000 mm with 80 voxels has a spacing of 101.27 mm.
    """

    size_mm: tuple[float, float, float]
    center_mm: tuple[float, float, float]
    voxels: tuple[int, int, int]

    def __post_init__(self) -> None:
        size = as_float_array(self.size_mm, "size_mm", (3,))
        center = as_float_array(self.center_mm, "center_mm", (3,))
        if np.any(size <= 0):
            raise ValueError(f"size_mm: expected three sizes > 0 mm, got {size.tolist()}")
        voxels = np.asarray(self.voxels)
        if voxels.shape != (3,) or not np.issubdtype(voxels.dtype, np.integer) or np.any(voxels < 2):
            raise ValueError(f"voxels: expected three integers >= 2 (centres include both edges), got {self.voxels}")
        object.__setattr__(self, "size_mm", tuple(float(v) for v in size))
        object.__setattr__(self, "center_mm", tuple(float(v) for v in center))
        object.__setattr__(self, "voxels", tuple(int(v) for v in voxels))

    @property
    def spacing_mm(self) -> np.ndarray:
        return np.asarray(self.size_mm) / (np.asarray(self.voxels) - 1)

    @property
    def origin_mm(self) -> np.ndarray:
        """World position of voxel (0, 0, 0), the box's minimum corner."""
        return np.asarray(self.center_mm) - np.asarray(self.size_mm) / 2

    @property
    def bounds_mm(self) -> np.ndarray:
        """``(2, 3)``: minimum and maximum corner."""
        return np.stack([self.origin_mm, self.origin_mm + np.asarray(self.size_mm)])

    @property
    def num_voxels(self) -> int:
        return math.prod(self.voxels)  # exact (np.prod would wrap past 2^63)

    def axis_centres(self, axis: int) -> np.ndarray:
        """Voxel centre coordinates along one axis (0 = x, 1 = y, 2 = z)."""
        return self.origin_mm[axis] + np.arange(self.voxels[axis]) * self.spacing_mm[axis]

    def voxel_centres(self) -> np.ndarray:
        """``(X, Y, Z, 3)`` world positions of all voxel centres."""
        grids = np.meshgrid(*(self.axis_centres(a) for a in range(3)), indexing="ij")
        return np.stack(grids, axis=-1)

    def index_to_world(self, index: np.ndarray) -> np.ndarray:
        """Voxel indices ``(..., 3)`` (integer or fractional) -> world mm."""
        return self.origin_mm + np.asarray(index, dtype=np.float64) * self.spacing_mm

    def world_to_index(self, points: np.ndarray) -> np.ndarray:
        """World mm ``(..., 3)`` -> fractional voxel indices."""
        return (np.asarray(points, dtype=np.float64) - self.origin_mm) / self.spacing_mm


def regrid_space(space: Space, spacing_mm: Sequence[float], size_mm: Sequence[float] | None = None,
                 center_mm: Sequence[float] | None = None) -> Space:
    """A space of (about) ``size_mm`` around ``center_mm`` (default: ``space``'s) with the grid
    spacing ``spacing_mm``: each axis gets the voxel count nearest ``size / spacing + 1`` rounded
    to a multiple of 4 (the networks' stride), and the size becomes ``(count - 1) x spacing``
    exactly. E.g. the Campus space (12 x 12 x 2 m) at the Shelf spacing (101.27 mm) gets
    120 x 120 x 20 voxels."""
    size = np.asarray(space.size_mm if size_mm is None else size_mm, dtype=np.float64)
    spacing = np.asarray(spacing_mm, dtype=np.float64)
    if spacing.shape != (3,) or np.any(spacing <= 0):
        raise ValueError(f"spacing_mm: expected three spacings > 0 mm, got {list(spacing_mm)}")
    counts = np.maximum(4, 4 * np.round((size / spacing + 1) / 4)).astype(int)
    c = np.asarray(space.center_mm if center_mm is None else center_mm, dtype=np.float64)
    sizes = (counts - 1) * spacing
    return Space((float(sizes[0]), float(sizes[1]), float(sizes[2])), (float(c[0]), float(c[1]), float(c[2])),
                 (int(counts[0]), int(counts[1]), int(counts[2])))
