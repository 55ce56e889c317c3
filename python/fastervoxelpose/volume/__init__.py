"""Multi-view heatmaps -> voxel evidence: the volume, the bird's-eye map, height columns and
box-masked person planes. Two backends with one meaning: ``"rust"`` (the fast CPU core) and
``"torch"`` (plain ``grid_sample``, the GPU path and the reference)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Sequence

import numpy as np
import torch

from .. import _core
from .._validation import as_float_array, check_shape, positive_int
from ..cameras import CameraRig
from ..coverage import coverage_maps, image_masks
from ..geometry import HeatmapGeometry
from ..space import Space
from ._inputs import Layout, as_channel_first_tensor, as_float32_numpy, resolve_heatmaps
from .torch_backend import TorchBackend

__all__ = ["VolumeBuilder", "PersonPlanes", "PreparedHeatmaps", "DEFAULT_MEMORY_LIMIT_BYTES", "MAX_ABS_HEATMAP_VALUE"]

#: Default cap on one sampling table or one kernel output (2 GiB).
DEFAULT_MEMORY_LIMIT_BYTES = 2 << 30

#: Largest accepted heatmap magnitude: with it, no sum over taps and views can overflow, so
#: finite heatmaps always give finite evidence (heatmaps are normally within [0, 1]).
MAX_ABS_HEATMAP_VALUE = 1e30

#: Bytes of one bilinear tap in the Rust table (a u32 pixel index and four f32 weights).
_TAP_BYTES = 20

Aggregation = Literal["mean", "visible"]
Backend = Literal["rust", "torch"]
Array = Any  # numpy array or torch tensor, matching the heatmaps' type


@dataclass(frozen=True)
class PersonPlanes:
    """Max-projections of each proposal's box-masked cube.

    ``planes`` is ``(K, 3, J, N, N)``: index 0 = xy (max over z; axes x, y), 1 = xz (max over y;
    axes x, z), 2 = yz (max over x; axes y, z). Voxel ``(i, j, k)`` of cube ``p`` sits at
    ``origins[p] + (i, j, k) * spacing_mm`` in world mm."""

    planes: Array
    origins: np.ndarray
    spacing_mm: float


@dataclass(frozen=True)
class PreparedHeatmaps:
    """One frame's heatmaps, checked and converted once for a :class:`VolumeBuilder`'s backend
    (:meth:`VolumeBuilder.prepare`); pass it to every kernel of that frame instead of the array.

    For the Rust backend this is a padded, cache-line-aligned channel-last copy with tiny values
    flushed (``nbytes`` of it); for the torch backend, the channel-first tensor."""

    data: Any  # _core.Heatmaps (rust) or a channel-first torch.Tensor (torch)
    joints: int
    is_torch: bool
    backend: Backend

    @property
    def nbytes(self) -> int:
        """Bytes held by the prepared copy."""
        if isinstance(self.data, torch.Tensor):
            return self.data.element_size() * self.data.numel()
        return int(self.data.nbytes)


class VolumeBuilder:
    """Builds voxel evidence from one frame of multi-view heatmaps.

    Args:
        rig: the cameras, in the order of the heatmaps' view axis.
        space: the capture space of the bird's-eye map and columns.
        geometry: heatmap geometry, one per view or one for all.
        aggregation: ``"mean"`` over all views (Faster VoxelPose) or ``"visible"``: mean over the
            views in which the voxel projects inside the image (VoxelPose).
        backend: ``"rust"`` (CPU, precomputed sampling table) or ``"torch"`` (``grid_sample``, any
            device).
        memory_limit_bytes: requests whose table or output would exceed this fail with a
            ``ValueError`` before allocating.

    Heatmaps may be numpy arrays or torch tensors, ``(V, H, W, J)`` or ``(V, J, H, W)``, with
    values finite and of magnitude <= ``MAX_ABS_HEATMAP_VALUE``; outputs are of the input's kind
    (torch in, torch out, on the input's device for the torch backend). Every kernel also takes
    the :class:`PreparedHeatmaps` of :meth:`prepare`: a frame used by several kernels (bird's-eye
    map, columns, planes) is then checked and converted once. Thread-safe: the table and prepared
    heatmaps are read-only once built.
    """

    def __init__(self, rig: CameraRig, space: Space, geometry: HeatmapGeometry | Sequence[HeatmapGeometry], *,
                 aggregation: Aggregation = "mean", backend: Backend = "rust",
                 memory_limit_bytes: int = DEFAULT_MEMORY_LIMIT_BYTES):
        if not isinstance(rig, CameraRig):
            raise ValueError(f"rig: expected a CameraRig, got {type(rig).__name__}")
        if not isinstance(space, Space):
            raise ValueError(f"space: expected a Space, got {type(space).__name__}")
        if aggregation not in ("mean", "visible"):
            raise ValueError(f"aggregation: expected 'mean' or 'visible', got {aggregation!r}")
        if backend not in ("rust", "torch"):
            raise ValueError(f"backend: expected 'rust' or 'torch', got {backend!r}")
        self.rig, self.space, self.aggregation, self.backend = rig, space, aggregation, backend
        self.memory_limit_bytes = positive_int(memory_limit_bytes, "memory_limit_bytes")
        self.views = _per_view_geometry(rig, geometry)
        self.heatmap_size = self.views[0].heatmap_size
        self._core_rig = _core.Rig(rig.packed(), np.array([v.image_size for v in self.views], dtype=np.int64),
                                   np.stack([v.image_to_heatmap for v in self.views]), self.heatmap_size)
        if backend == "rust":
            # Checked here in exact integers too: the core's byte count is a usize product, which
            # wraps for absurd voxel counts (e.g. 2^32 x 2^32 x 2) and would pass its own check.
            self._check_memory(space.num_voxels * (len(rig) * _TAP_BYTES + 5),
                               f"the sampling table of {space.voxels} voxels x {len(rig)} views")
            self._table = _core.SamplingTable(self._core_rig, space.size_mm, space.center_mm, space.voxels,
                                              aggregation, self.memory_limit_bytes)
        else:
            table_bytes = space.num_voxels * len(rig) * 12
            self._check_memory(table_bytes, f"the sampling grid of {space.voxels} voxels x {len(rig)} views")
            self._torch = TorchBackend(rig, space, self.views, aggregation)
        self._coverage: np.ndarray | None = None

    @property
    def table_nbytes(self) -> int:
        """Bytes held by the Rust sampling table (0 for the torch backend)."""
        return self._table.nbytes if self.backend == "rust" else 0

    # --- kernels --------------------------------------------------------------------------------
    def prepare(self, heatmaps: Array, *, layout: Layout = "auto") -> PreparedHeatmaps:
        """Checks one frame's heatmaps and converts them for this builder's backend, once."""
        if isinstance(heatmaps, PreparedHeatmaps):
            if heatmaps.backend != self.backend:
                raise ValueError(f"heatmaps: prepared for the {heatmaps.backend} backend, this builder uses "
                                 f"{self.backend}")
            return heatmaps
        hm = resolve_heatmaps(heatmaps, len(self.rig), self.heatmap_size, layout)
        if self.backend == "rust":
            prepared = _core.Heatmaps(self._core_rig, as_float32_numpy(hm), hm.channel_last, self.memory_limit_bytes)
        else:
            prepared = as_channel_first_tensor(hm, None)
            if not bool((prepared.abs() <= MAX_ABS_HEATMAP_VALUE).all()):  # NaN fails the comparison too
                raise ValueError(f"heatmaps: expected finite values of magnitude <= {MAX_ABS_HEATMAP_VALUE:g}, "
                                 "got NaN, Inf or larger values")
        return PreparedHeatmaps(prepared, hm.joints, hm.is_torch, self.backend)

    def volume(self, heatmaps: Array | PreparedHeatmaps, *, layout: Layout = "auto") -> Array:
        """The full volume ``(J, X, Y, Z)`` (parity/debug path: the fast paths never store it)."""
        hm = self.prepare(heatmaps, layout=layout)
        self._check_memory(hm.joints * self.space.num_voxels * 4, "the volume")
        if self.backend == "rust":
            return _like(hm, self._table.volume(hm.data))
        return _like(hm, self._torch.volume(hm.data))

    def bev(self, heatmaps: Array | PreparedHeatmaps, *, layout: Layout = "auto") -> Array:
        """The bird's-eye map ``(J, X, Y)``: max over z of the volume, which is never stored."""
        hm = self.prepare(heatmaps, layout=layout)
        if self.backend == "rust":
            return _like(hm, self._table.bev(hm.data))
        return _like(hm, self._torch.bev(hm.data))

    def coverage(self) -> np.ndarray:
        """The rig's coverage maps ``(2, X, Y)`` float32 (:func:`fastervoxelpose.coverage.coverage_maps`),
        computed once per builder; needs the ``"mean"`` aggregation."""
        if self.aggregation != "mean":
            raise ValueError(f"aggregation: coverage maps need 'mean' (the share of the views that see a voxel), "
                             f"this builder uses {self.aggregation!r}")
        if self._coverage is None:  # two threads may both compute it: the same value, assigned atomically
            coverage = coverage_maps(np.asarray(self.volume(image_masks(self.views)))[0], len(self.rig))
            coverage.setflags(write=False)  # shared by every frame of the rig
            self._coverage = coverage
        return self._coverage

    def columns(self, heatmaps: Array | PreparedHeatmaps, cells: Any, *, layout: Layout = "auto") -> Array:
        """Height columns ``(K, J, Z)`` of the volume at ``(K, 2)`` integer cells ``(ix, iy)``."""
        hm = self.prepare(heatmaps, layout=layout)
        cells_array = np.asarray(cells.cpu() if isinstance(cells, torch.Tensor) else cells)
        if cells_array.size == 0:
            cells_array = cells_array.reshape(0, 2)
        check_shape(cells_array, "cells", (None, 2))
        if not np.issubdtype(cells_array.dtype, np.integer):
            raise ValueError(f"cells: expected integer (ix, iy) indices, got dtype {cells_array.dtype}")
        nx, ny, _ = self.space.voxels
        bad = (cells_array[:, 0] < 0) | (cells_array[:, 0] >= nx) | (cells_array[:, 1] < 0) | (cells_array[:, 1] >= ny)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"cells[{k}]: expected 0 <= ix < {nx} and 0 <= iy < {ny}, got {tuple(int(v) for v in cells_array[k])}")
        cells_array = np.ascontiguousarray(cells_array, dtype=np.int64)
        if self.backend == "rust":
            return _like(hm, self._table.columns(hm.data, cells_array))
        return _like(hm, self._torch.columns(hm.data, cells_array))

    def person_planes(self, heatmaps: Array | PreparedHeatmaps, centres: Any, box_sizes: Any, *, cube_size_mm: float = 2000.0,
                      cube_voxels: int = 64, clip_to_space: bool = False, layout: Layout = "auto") -> PersonPlanes:
        """Planes of each proposal's cube (``PersonPlanes``).

        Args:
            centres: ``(K, 3)`` cube centres in world mm (the cube is centred exactly there).
            box_sizes: ``(K, 2)`` box width (x) and depth (y) in mm; cube voxels whose centre is
                outside the box in x or y are zero (the full height is kept, as the reference).
            cube_size_mm, cube_voxels: the cube's edge and voxels per axis (centres include edges).
            clip_to_space: also zero the voxels outside ``space`` (the reference does this).
        """
        hm = self.prepare(heatmaps, layout=layout)
        centres_array = _proposal_array(centres, "centres", 3)
        boxes = _proposal_array(box_sizes, "box_sizes", 2)
        if len(boxes) != len(centres_array):
            raise ValueError(f"box_sizes: expected one box per centre ({len(centres_array)}), got {len(boxes)}")
        if np.any(boxes < 0):
            raise ValueError(f"box_sizes: expected widths and depths >= 0 mm, got {boxes[boxes < 0][:3].tolist()}")
        size = float(cube_size_mm)
        if not (np.isfinite(size) and size > 0):
            raise ValueError(f"cube_size_mm: expected a finite size > 0, got {cube_size_mm!r}")
        n = positive_int(cube_voxels, "cube_voxels")
        if n < 2:
            raise ValueError(f"cube_voxels: expected at least 2 (centres include both edges), got {n}")
        self._check_memory(len(centres_array) * 3 * hm.joints * n * n * 4, f"planes of {len(centres_array)} cubes")
        bounds = self.space.bounds_mm if clip_to_space else None
        if self.backend == "rust":
            planes, origins, spacing = _core.person_planes(
                self._core_rig, hm.data, centres_array, boxes, size, n, self.aggregation,
                None if bounds is None else np.ascontiguousarray(bounds), self.memory_limit_bytes)
            return PersonPlanes(_like(hm, planes), origins, spacing)
        planes, origins, spacing = self._torch.person_planes(hm.data, centres_array, boxes, size, n,
                                                             bounds)
        return PersonPlanes(_like(hm, planes), origins, spacing)

    # --- helpers --------------------------------------------------------------------------------
    def _check_memory(self, nbytes: int, what: str) -> None:
        if nbytes > self.memory_limit_bytes:
            raise ValueError(f"memory_limit_bytes: {what} needs {nbytes / 2**20:.1f} MiB, over the limit of "
                             f"{self.memory_limit_bytes / 2**20:.1f} MiB")


def _per_view_geometry(rig: CameraRig, geometry: HeatmapGeometry | Sequence[HeatmapGeometry]) -> list[HeatmapGeometry]:
    views = [geometry] * len(rig) if isinstance(geometry, HeatmapGeometry) else list(geometry)
    if len(views) != len(rig):
        raise ValueError(f"geometry: expected one HeatmapGeometry or {len(rig)} (one per camera), got {len(views)}")
    for i, (view, cam) in enumerate(zip(views, rig)):
        if not isinstance(view, HeatmapGeometry):
            raise ValueError(f"geometry[{i}]: expected a HeatmapGeometry, got {type(view).__name__}")
        if view.heatmap_size != views[0].heatmap_size:
            raise ValueError(f"geometry[{i}].heatmap_size: expected {views[0].heatmap_size} like view 0 "
                             f"(heatmaps are stacked), got {view.heatmap_size}")
        if cam.image_size is not None and cam.image_size != view.image_size:
            raise ValueError(f"geometry[{i}].image_size: expected camera {cam.name or i}'s image size "
                             f"{cam.image_size}, got {view.image_size}")
    return views


def _proposal_array(value: Any, name: str, width: int) -> np.ndarray:
    array = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else value
    array = np.asarray(array, dtype=np.float64)
    if array.size == 0:
        array = array.reshape(0, width)
    return np.ascontiguousarray(as_float_array(array, name, (None, width)))


def _like(hm: PreparedHeatmaps, result: np.ndarray | torch.Tensor) -> Array:
    """Returns ``result`` as the caller's kind: numpy in -> numpy out, torch in -> torch out."""
    if hm.is_torch:
        return torch.from_numpy(result) if isinstance(result, np.ndarray) else result
    return result.cpu().numpy() if isinstance(result, torch.Tensor) else result
