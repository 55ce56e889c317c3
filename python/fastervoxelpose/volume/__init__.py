"""Multi-view heatmaps -> voxel evidence: the volume, the bird's-eye map, height columns and
box-masked person planes. Two backends with one meaning: ``"rust"`` (the fast CPU core) and
``"torch"`` (plain ``grid_sample``, the GPU path and the reference)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Literal, Sequence

import numpy as np
import torch

from ..core import kernels
from ..core.cameras import CameraRig
from ..core.coverage import coverage_maps, image_masks
from ..core.geometry import HeatmapGeometry
from ..core.space import Space
from ..core.validation import as_float_array, check_shape, positive_int
from ._inputs import HeatmapInput, Layout, as_channel_first_tensor, as_float32_numpy, resolve_heatmaps
from .torch_backend import TorchBackend

__all__ = ["VolumeBuilder", "PersonPlanes", "PreparedHeatmaps", "PreparedBatch", "NoGradientWarning",
           "DEFAULT_MEMORY_LIMIT_BYTES", "MAX_ABS_HEATMAP_VALUE"]

#: Default cap on one sampling table or one kernel output (2 GiB).
DEFAULT_MEMORY_LIMIT_BYTES = kernels.DEFAULT_MEMORY_LIMIT_BYTES

#: Largest accepted heatmap magnitude: with it, no sum over taps and views can overflow, so
#: finite heatmaps always give finite evidence (heatmaps are normally within [0, 1]).
MAX_ABS_HEATMAP_VALUE = 1e30

#: Bytes of one bilinear tap in the Rust table (a u32 pixel index and four f32 weights).
_TAP_BYTES = 20

Aggregation = Literal["mean", "visible"]
Backend = Literal["rust", "torch"]
Array = Any  # numpy array or torch tensor, matching the heatmaps' type


class NoGradientWarning(UserWarning):
    """Heatmaps that require grad were given to the Rust backend, whose outputs carry no gradient."""


@dataclass(frozen=True)
class PersonPlanes:
    """Max-projections of each proposal's box-masked cube.

    ``planes`` is ``(K, 3, J, N, N)``: index 0 = xy (max over z; axes x, y), 1 = xz (max over y;
    axes x, z), 2 = yz (max over x; axes y, z). Voxel ``(i, j, k)`` of cube ``p`` sits at
    ``origins[p] + (i, j, k) * spacing_mm`` in world mm. For a batch of heatmaps, ``planes`` is
    ``(B, K, 3, J, N, N)`` and ``origins`` ``(B, K, 3)``."""

    planes: Array
    origins: np.ndarray
    spacing_mm: float


@dataclass(frozen=True)
class PreparedHeatmaps:
    """One frame's heatmaps, checked and converted once for a :class:`VolumeBuilder`'s backend
    (:meth:`VolumeBuilder.prepare`); pass it to every kernel of that frame instead of the array.

    For the Rust backend this is a padded, cache-line-aligned channel-last copy with tiny values
    flushed (``nbytes`` of it); for the torch backend, the channel-first tensor (float32, or
    float64 for float64 heatmaps). ``dtype`` is the caller's: outputs are returned in it."""

    data: Any  # kernels.Heatmaps (rust) or a channel-first torch.Tensor (torch)
    joints: int
    is_torch: bool
    backend: Backend
    dtype: Any  # np.dtype or torch.dtype of the caller's heatmaps

    @property
    def nbytes(self) -> int:
        """Bytes held by the prepared copy."""
        if isinstance(self.data, torch.Tensor):
            return self.data.element_size() * self.data.numel()
        return int(self.data.nbytes)


@dataclass(frozen=True)
class PreparedBatch:
    """A batch of frames ``(B, V, ...)`` prepared by :meth:`VolumeBuilder.prepare`: one
    :class:`PreparedHeatmaps` per frame; every kernel returns its per-frame outputs stacked."""

    frames: tuple[PreparedHeatmaps, ...]

    @property
    def backend(self) -> Backend:
        return self.frames[0].backend

    @property
    def joints(self) -> int:
        return self.frames[0].joints

    @property
    def nbytes(self) -> int:
        """Bytes held by the prepared copies."""
        return sum(frame.nbytes for frame in self.frames)

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[PreparedHeatmaps]:
        return iter(self.frames)


@dataclass(frozen=True)
class _FramesOnDemand:
    """A raw batch given straight to a kernel: each frame is prepared when the kernel reaches it,
    so that only one prepared copy is alive at a time (and still in cache for the kernel)."""

    builder: VolumeBuilder
    heatmaps: HeatmapInput

    @property
    def joints(self) -> int:
        return self.heatmaps.joints

    def __len__(self) -> int:
        return int(self.heatmaps.data.shape[0])

    def __iter__(self) -> Iterator[PreparedHeatmaps]:
        return (self.builder._prepare_frame(self.heatmaps.frame(b)) for b in range(len(self)))


Prepared = PreparedHeatmaps | PreparedBatch
Frames = PreparedHeatmaps | PreparedBatch | _FramesOnDemand


class VolumeBuilder:
    """Builds voxel evidence from one frame (or a batch of frames) of multi-view heatmaps.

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

    Heatmaps may be numpy arrays or torch tensors, ``(V, H, W, J)`` or ``(V, J, H, W)``, or a
    batch ``(B, V, ...)`` of either (every output then gains the leading batch axis), float32,
    float16, bfloat16 or float64, with values finite and of magnitude <= ``MAX_ABS_HEATMAP_VALUE``.
    Outputs are of the input's kind and dtype (torch in, torch out, on the input's device for the
    torch backend). The Rust backend computes in float32 on the CPU: other dtypes are converted
    first, and a tensor on another device is refused (never copied behind the caller's back).
    Every kernel also takes the :class:`PreparedHeatmaps` (or :class:`PreparedBatch`) of
    :meth:`prepare`: a frame used by several kernels (bird's-eye map, columns, planes) is then
    checked and converted once. Thread-safe: the table and prepared heatmaps are read-only once
    built. Picklable (the rig, space and geometry travel; the table is rebuilt on unpickling) and
    safe to use in forked worker processes.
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
        self._core_rig = kernels.Rig(rig.packed(), np.array([v.image_size for v in self.views], dtype=np.int64),
                                   np.stack([v.image_to_heatmap for v in self.views]), self.heatmap_size)
        if backend == "rust":
            # Checked here in exact integers too: the core's byte count is a usize product, which
            # wraps for absurd voxel counts (e.g. 2^32 x 2^32 x 2) and would pass its own check.
            self._check_memory(space.num_voxels * (len(rig) * _TAP_BYTES + 5),
                               f"the sampling table of {space.voxels} voxels x {len(rig)} views")
            self._table = kernels.SamplingTable(self._core_rig, space.size_mm, space.center_mm, space.voxels,
                                              aggregation, self.memory_limit_bytes)
        else:
            table_bytes = space.num_voxels * len(rig) * 12
            self._check_memory(table_bytes, f"the sampling grid of {space.voxels} voxels x {len(rig)} views")
            self._torch = TorchBackend(rig, space, self.views, aggregation)
        self._coverage: np.ndarray | None = None
        self._warned_no_gradient = False

    def __getstate__(self) -> dict[str, Any]:
        """What pickling keeps: the arguments and the coverage maps; the Rust objects are rebuilt."""
        return {"rig": self.rig, "space": self.space, "geometry": self.views, "aggregation": self.aggregation,
                "backend": self.backend, "memory_limit_bytes": self.memory_limit_bytes, "coverage": self._coverage}

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        coverage = state.pop("coverage")
        rig, space, geometry = state.pop("rig"), state.pop("space"), state.pop("geometry")
        self.__init__(rig, space, geometry, **state)  # type: ignore[misc]
        self._coverage = coverage

    @property
    def table_nbytes(self) -> int:
        """Bytes held by the Rust sampling table (0 for the torch backend)."""
        return self._table.nbytes if self.backend == "rust" else 0

    # --- kernels --------------------------------------------------------------------------------
    def prepare(self, heatmaps: Array | Prepared, *, layout: Layout = "auto") -> Prepared:
        """Checks one frame's heatmaps (or a batch's) and converts them for this builder's
        backend, once: a :class:`PreparedHeatmaps`, or a :class:`PreparedBatch` for ``(B, V, ...)``.

        Raises:
            ValueError: bad heatmaps (type, dtype, shape, values), or a tensor on a device other
                than the CPU given to the Rust backend.
        """
        frames = self._frames(heatmaps, layout)
        return PreparedBatch(tuple(frames)) if isinstance(frames, _FramesOnDemand) else frames

    def _frames(self, heatmaps: Array | Prepared, layout: Layout) -> Frames:
        """The kernels' input: one prepared frame, a prepared batch, or a raw batch whose frames
        are prepared one at a time."""
        if isinstance(heatmaps, (PreparedHeatmaps, PreparedBatch)):
            if heatmaps.backend != self.backend:
                raise ValueError(f"heatmaps: prepared for the {heatmaps.backend} backend, this builder uses "
                                 f"{self.backend}")
            return heatmaps
        hm = resolve_heatmaps(heatmaps, len(self.rig), self.heatmap_size, layout)
        if isinstance(hm.data, torch.Tensor):
            self._check_tensor(hm.data)
        return _FramesOnDemand(self, hm) if hm.batched else self._prepare_frame(hm)

    def _prepare_frame(self, hm: HeatmapInput) -> PreparedHeatmaps:
        if self.backend == "rust":
            core_heatmaps = kernels.Heatmaps(self._core_rig, as_float32_numpy(hm), hm.channel_last,
                                           self.memory_limit_bytes)
            return PreparedHeatmaps(core_heatmaps, hm.joints, hm.is_torch, self.backend, hm.dtype)
        tensor = as_channel_first_tensor(hm)
        if not bool((tensor.abs() <= MAX_ABS_HEATMAP_VALUE).all()):  # NaN fails the comparison too
            raise ValueError(f"heatmaps: expected finite values of magnitude <= {MAX_ABS_HEATMAP_VALUE:g}, "
                             "got NaN, Inf or larger values")
        return PreparedHeatmaps(tensor, hm.joints, hm.is_torch, self.backend, hm.dtype)

    def _check_tensor(self, tensor: torch.Tensor) -> None:
        """The Rust backend refuses tensors off the CPU and warns (once) that it drops gradients."""
        if self.backend != "rust":
            return
        if tensor.device.type != "cpu":
            raise ValueError(f"heatmaps: expected a CPU tensor for the rust backend (a CPU-only kernel), got one on "
                             f"{tensor.device}; build the VolumeBuilder with backend='torch' to run on "
                             f"{tensor.device}, or pass heatmaps.cpu() to copy them to the host")
        if tensor.requires_grad and not self._warned_no_gradient:
            self._warned_no_gradient = True
            warnings.warn("heatmaps require grad, but the rust backend runs outside autograd: its outputs carry no "
                          "gradient. Build the VolumeBuilder with backend='torch' (differentiable through "
                          "grid_sample) to backpropagate to the heatmaps, or pass heatmaps.detach() to silence this "
                          "warning (given once per builder)", NoGradientWarning, stacklevel=4)

    def volume(self, heatmaps: Array | Prepared, *, layout: Layout = "auto") -> Array:
        """The full volume ``(J, X, Y, Z)``, or ``(B, J, X, Y, Z)`` for a batch (parity/debug path:
        the fast paths never store it)."""
        hm = self._frames(heatmaps, layout)
        self._check_memory(_frame_count(hm) * hm.joints * self.space.num_voxels * 4, "the volume")
        return _per_frame(hm, lambda frame, _: _like(frame, self._table.volume(frame.data) if self.backend == "rust"
                                                     else self._torch.volume(frame.data)))

    def bev(self, heatmaps: Array | Prepared, *, layout: Layout = "auto") -> Array:
        """The bird's-eye map ``(J, X, Y)``, or ``(B, J, X, Y)`` for a batch: max over z of the
        volume, which is never stored."""
        hm = self._frames(heatmaps, layout)
        return _per_frame(hm, lambda frame, _: _like(frame, self._table.bev(frame.data) if self.backend == "rust"
                                                     else self._torch.bev(frame.data)))

    def coverage(self) -> np.ndarray:
        """The rig's coverage maps ``(2, X, Y)`` float32 (:func:`fastervoxelpose.core.coverage.coverage_maps`),
        computed once per builder; needs the ``"mean"`` aggregation."""
        if self.aggregation != "mean":
            raise ValueError(f"aggregation: coverage maps need 'mean' (the share of the views that see a voxel), "
                             f"this builder uses {self.aggregation!r}")
        if self._coverage is None:  # two threads may both compute it: the same value, assigned atomically
            coverage = coverage_maps(np.asarray(self.volume(image_masks(self.views)))[0], len(self.rig))
            coverage.setflags(write=False)  # shared by every frame of the rig
            self._coverage = coverage
        return self._coverage

    def columns(self, heatmaps: Array | Prepared, cells: Any, *, layout: Layout = "auto") -> Array:
        """Height columns ``(K, J, Z)`` of the volume at ``(K, 2)`` integer cells ``(ix, iy)``.

        For a batch, ``cells`` is ``(K, 2)`` (the same cells in every frame) or ``(B, K, 2)``, and
        the columns ``(B, K, J, Z)``."""
        hm = self._frames(heatmaps, layout)
        cells_array = np.asarray(cells.cpu() if isinstance(cells, torch.Tensor) else cells)
        if not isinstance(hm, PreparedHeatmaps) and cells_array.ndim == 3:
            check_shape(cells_array, "cells", (len(hm), None, 2))
            return _per_frame(hm, lambda frame, b: self.columns(frame, cells_array[b]))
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
        return _per_frame(hm, lambda frame, _: _like(frame, self._table.columns(frame.data, cells_array)
                                                     if self.backend == "rust"
                                                     else self._torch.columns(frame.data, cells_array)))

    def person_planes(self, heatmaps: Array | Prepared, centres: Any, box_sizes: Any, *, cube_size_mm: float = 2000.0,
                      cube_voxels: int = 64, clip_to_space: bool = False, layout: Layout = "auto") -> PersonPlanes:
        """Planes of each proposal's cube (``PersonPlanes``).

        Args:
            centres: ``(K, 3)`` cube centres in world mm (the cube is centred exactly there).
            box_sizes: ``(K, 2)`` box width (x) and depth (y) in mm; cube voxels whose centre is
                outside the box in x or y are zero (the full height is kept, as the reference).
            cube_size_mm, cube_voxels: the cube's edge and voxels per axis (centres include edges).
            clip_to_space: also zero the voxels outside ``space`` (the reference does this).

        For a batch, ``centres`` and ``box_sizes`` are ``(K, 3)`` and ``(K, 2)`` (the same cubes in
        every frame) or ``(B, K, 3)`` and ``(B, K, 2)``; planes and origins gain the batch axis.
        """
        hm = self._frames(heatmaps, layout)
        if not isinstance(hm, PreparedHeatmaps):
            return self._batch_person_planes(hm, centres, box_sizes, cube_size_mm=cube_size_mm,
                                             cube_voxels=cube_voxels, clip_to_space=clip_to_space)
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
            planes, origins, spacing = kernels.person_planes(
                self._core_rig, hm.data, centres_array, boxes, size, n, self.aggregation,
                None if bounds is None else np.ascontiguousarray(bounds), self.memory_limit_bytes)
            return PersonPlanes(_like(hm, planes), origins, spacing)
        torch_planes, origins, spacing = self._torch.person_planes(hm.data, centres_array, boxes, size, n, bounds)
        return PersonPlanes(_like(hm, torch_planes), origins, spacing)

    def _batch_person_planes(self, batch: PreparedBatch | _FramesOnDemand, centres: Any, box_sizes: Any,
                             **cube: Any) -> PersonPlanes:
        centres_array = _batch_proposals(centres, "centres", len(batch), 3)
        boxes = _batch_proposals(box_sizes, "box_sizes", len(batch), 2)
        results = [self.person_planes(frame, centres_array[b], boxes[b], **cube) for b, frame in enumerate(batch)]
        planes = [r.planes for r in results]
        stacked = torch.stack(planes) if isinstance(planes[0], torch.Tensor) else np.stack(planes)
        return PersonPlanes(stacked, np.stack([r.origins for r in results]), results[0].spacing_mm)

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


def _batch_proposals(value: Any, name: str, batch: int, width: int) -> np.ndarray:
    """Per-frame proposals ``(B, K, width)`` from ``(K, width)`` (shared by every frame) or
    ``(B, K, width)``."""
    try:
        array = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected numbers of shape (K, {width}) or (B={batch}, K, {width}), "
                         f"got {type(value).__name__}") from exc
    if array.ndim == 3:
        check_shape(array, name, (batch, None, width))
        return array
    return np.broadcast_to(array, (batch, *array.shape))  # the same proposals in every frame


def _frame_count(hm: Frames) -> int:
    return 1 if isinstance(hm, PreparedHeatmaps) else len(hm)


def _per_frame(hm: Frames, kernel: Callable[[PreparedHeatmaps, int], Array]) -> Array:
    """``kernel(frame, index)`` for one frame, or its outputs over a batch stacked on a new first axis."""
    if isinstance(hm, PreparedHeatmaps):
        return kernel(hm, 0)
    outputs = [kernel(frame, b) for b, frame in enumerate(hm)]
    return torch.stack(outputs) if isinstance(outputs[0], torch.Tensor) else np.stack(outputs)


def _like(hm: PreparedHeatmaps, result: np.ndarray | torch.Tensor) -> Array:
    """Returns ``result`` as the caller's kind and dtype: numpy in -> numpy out, torch in -> torch
    out (float16, bfloat16 and float64 heatmaps give outputs of their dtype)."""
    if hm.is_torch:
        tensor = torch.from_numpy(result) if isinstance(result, np.ndarray) else result
        return tensor if tensor.dtype == hm.dtype else tensor.to(hm.dtype)
    array = result.cpu().numpy() if isinstance(result, torch.Tensor) else result
    return array if array.dtype == hm.dtype else array.astype(hm.dtype)
