"""The model's proposal and joint operations, written once for numpy and torch.

The torch model (:mod:`fastervoxelpose.models`) and the torch-free ONNX path
(:mod:`fastervoxelpose.runtime.onnx`) run the same four operations on their own arrays:
:func:`top_k_peaks`, :func:`proposal_xy`, :func:`height_from_heatmap`, :func:`soft_argmax_2d` and
:func:`fuse_planes`.
Each is written here once, against an :class:`ArrayOps`: the few primitives whose spelling
differs between the libraries. :data:`NUMPY` is numpy's; the torch one lives in
:mod:`fastervoxelpose.models.ops` (this module does not import torch). The primitives keep each
library's own kernels (torch's max-pool, top-k and softmax), so the torch model computes what it
computed before these were shared.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

__all__ = ["ArrayOps", "NumpyOps", "NUMPY", "PLANE_AXES", "ROOT_REFINEMENTS", "top_k_peaks", "refine_peak_1d",
           "refine_peak_2d", "proposal_xy", "proposal_scores", "height_from_heatmap", "soft_argmax_2d", "fuse_planes"]

#: How a proposal's x-y position is refined within its bird's-eye cell (``ModelConfig.root_refinement``).
ROOT_REFINEMENTS = ("peak", "offset", "none")

#: World axes (0 = x, 1 = y, 2 = z) of the two image axes of each plane: xy, xz, yz.
PLANE_AXES = ((0, 1), (0, 2), (1, 2))

Array = Any  # a numpy array or a torch tensor, as the ArrayOps in use


class ArrayOps(Protocol):
    """The primitives the operations need; the rest is the arithmetic, indexing and comparison
    both libraries spell alike."""

    def max_pool_3x3(self, maps: Array) -> Array:
        """``(B, X, Y)``: each cell's 3x3 neighbourhood maximum (outside the map: -inf)."""

    def top_k(self, values: Array, k: int) -> tuple[Array, Array]:
        """``(B, N)`` -> the ``k`` largest values ``(B, k)`` and their indices, descending."""

    def max_last(self, values: Array) -> tuple[Array, Array]:
        """The maximum over the last axis and its index."""

    def take_last(self, values: Array, index: Array) -> Array:
        """``values[..., index]`` per row: ``(..., Z)`` at ``(...)`` -> ``(...)``."""

    def take_along_last(self, values: Array, index: Array) -> Array:
        """Several entries per row: ``(B, N)`` at ``(B, K)`` -> ``(B, K)``."""

    def softmax_last(self, values: Array, scale: float) -> Array:
        """``softmax(scale * values)`` over the last axis, in float32 (``values`` made float32 first)."""

    def where(self, condition: Array, a: Array, b: Array | float) -> Array: ...

    def clip(self, values: Array, low: float | None, high: float | None) -> Array: ...

    def stack(self, arrays: list[Array], axis: int) -> Array: ...

    def arange(self, n: int, like: Array) -> Array:
        """``0 .. n - 1`` in ``like``'s float dtype (and device)."""

    def isfinite(self, values: Array) -> Array: ...

    def as_float(self, index: Array, like: Array) -> Array:
        """Integer ``index`` in ``like``'s float dtype."""


class NumpyOps:
    """:class:`ArrayOps` for numpy (float32 in, float32 out)."""

    def max_pool_3x3(self, maps: np.ndarray) -> np.ndarray:
        _, nx, ny = maps.shape
        padded = np.pad(maps, ((0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
        return np.max(np.stack([padded[:, i:i + nx, j:j + ny] for i in range(3) for j in range(3)]), axis=0)

    def top_k(self, values: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        index = np.argsort(-values, axis=1, kind="stable")[:, :k]  # ties: the lower index first
        return np.take_along_axis(values, index, axis=1), index

    def max_last(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        index = np.argmax(values, axis=-1)
        return self.take_last(values, index), index

    def take_last(self, values: np.ndarray, index: np.ndarray) -> np.ndarray:
        return np.take_along_axis(values, index[..., None], -1)[..., 0]

    def take_along_last(self, values: np.ndarray, index: np.ndarray) -> np.ndarray:
        return np.take_along_axis(values, index, -1)

    def softmax_last(self, values: np.ndarray, scale: float) -> np.ndarray:
        logits = np.float32(scale) * values.astype(np.float32)
        e = np.exp(logits - logits.max(-1, keepdims=True))
        return e / e.sum(-1, keepdims=True)

    def where(self, condition: np.ndarray, a: np.ndarray, b: np.ndarray | float) -> np.ndarray:
        return np.where(condition, a, np.asarray(b, dtype=a.dtype))

    def clip(self, values: np.ndarray, low: float | None, high: float | None) -> np.ndarray:
        return np.clip(values, low, high)

    def stack(self, arrays: list[np.ndarray], axis: int) -> np.ndarray:
        return np.stack(arrays, axis=axis)

    def arange(self, n: int, like: np.ndarray) -> np.ndarray:
        return np.arange(n, dtype=like.dtype)

    def isfinite(self, values: np.ndarray) -> np.ndarray:
        return np.isfinite(values)

    def as_float(self, index: np.ndarray, like: np.ndarray) -> np.ndarray:
        return index.astype(like.dtype)


NUMPY = NumpyOps()


def top_k_peaks(heatmap: Array, k: int, xp: ArrayOps = NUMPY) -> tuple[Array, Array, Array]:
    """3x3 max-pool NMS (a cell is kept when it equals the max of its 3x3 neighbourhood), then
    the K largest kept cells of each map (docs/METHOD.md §4.3).

    The flat index ``f`` of an ``X x Y`` map splits as ``ix = f // Y``, ``iy = f % Y``: the
    reference splits with X, which is wrong for non-square grids. Non-maxima are set to -inf (the
    reference sets them to 0, which would rank them above negative raw maxima).

    Args:
        heatmap: ``(B, X, Y)`` maps.
        k: how many cells per map.
        xp: the array library's primitives.

    Returns:
        ``cells`` ``(B, K, 2)`` int64 ``(ix, iy)``, ``values`` ``(B, K)`` and ``is_peak`` ``(B, K)``
        (False for slots filled when a map has fewer than K local maxima; their value is -inf).

    Raises:
        ValueError: not three dimensions, or ``k`` outside ``[1, X * Y]``.
    """
    if len(heatmap.shape) != 3:
        raise ValueError(f"heatmap: expected (B, X, Y), got shape {tuple(heatmap.shape)}")
    b, nx, ny = heatmap.shape
    if not 1 <= k <= nx * ny:
        raise ValueError(f"k: expected 1 <= k <= {nx * ny} (cells of the map), got {k}")
    kept = xp.where(heatmap == xp.max_pool_3x3(heatmap), heatmap, float("-inf"))
    values, flat = xp.top_k(kept.reshape(b, nx * ny), k)
    return xp.stack([flat // ny, flat % ny], -1), values, xp.isfinite(values)


def _parabola_vertex(left: Array, centre: Array, right: Array, inside: Array, xp: ArrayOps) -> Array:
    """The vertex offset of the parabola through three neighbouring values, clamped to +-0.5;
    0 where ``inside`` is False (a border bin) or the parabola does not open downwards."""
    curvature = left - 2 * centre + right
    inner = inside & (curvature < 0)
    delta = 0.5 * (left - right) / xp.where(inner, curvature, 1.0)
    return xp.where(inner, xp.clip(delta, -0.5, 0.5), 0.0)


def refine_peak_1d(values: Array, index: Array, xp: ArrayOps = NUMPY) -> Array:
    """Sub-bin position of a 1D peak: the vertex of the parabola through the peak bin and its two
    neighbours, clamped to +-0.5 bin; peaks on the first or last bin, or where the parabola does
    not open downwards, are not refined.

    Args:
        values: ``(P, Z)`` maps; index: ``(P,)`` integer peak bins.
        xp: the array library's primitives.

    Returns:
        ``(P,)`` fractional bin positions, in ``values``' dtype.
    """
    z = values.shape[-1]
    left = xp.take_last(values, xp.clip(index - 1, 0, None))
    centre = xp.take_last(values, index)
    right = xp.take_last(values, xp.clip(index + 1, None, z - 1))
    return xp.as_float(index, values) + _parabola_vertex(left, centre, right, (index > 0) & (index < z - 1), xp)


def refine_peak_2d(heatmap: Array, cells: Array, xp: ArrayOps = NUMPY) -> Array:
    """Sub-cell positions of peaks of ``(B, X, Y)`` maps at ``cells`` ``(B, K, 2)`` (int64
    ``(ix, iy)``): along each axis, :func:`refine_peak_1d`'s parabola through the cell and its
    two neighbours on that axis. Returns ``(B, K, 2)`` fractional ``(ix, iy)``, in ``heatmap``'s
    dtype.

    The detector's root heatmap is a Gaussian around each root, sampled at the cell centres, so
    the values beside a peak say where in the cell the root is: on the shipped models this
    takes the x-y root error on validation scenes from 75 to 60-62 mm (mean; median 56 to
    37-41 mm), where their offset heads, trained with an L1 loss, learned offsets of ~0.
    """
    b, nx, ny = heatmap.shape
    flat = heatmap.reshape(b, nx * ny)
    ix, iy = cells[..., 0], cells[..., 1]

    def at(dx: int, dy: int) -> Array:
        return xp.take_along_last(flat, xp.clip(ix + dx, 0, nx - 1) * ny + xp.clip(iy + dy, 0, ny - 1))
    centre = at(0, 0)
    dx = _parabola_vertex(at(-1, 0), centre, at(1, 0), (ix > 0) & (ix < nx - 1), xp)
    dy = _parabola_vertex(at(0, -1), centre, at(0, 1), (iy > 0) & (iy < ny - 1), xp)
    return xp.stack([xp.as_float(ix, heatmap) + dx, xp.as_float(iy, heatmap) + dy], -1)


def proposal_xy(heatmap: Array, cells: Array, offset_map: Array | None, refinement: str,
                xp: ArrayOps = NUMPY) -> Array:
    """The fractional bird's-eye position ``(B, K, 2)`` of the proposals at ``cells``
    ``(B, K, 2)`` of the root ``heatmap`` ``(B, X, Y)``, by ``refinement`` (one of
    :data:`ROOT_REFINEMENTS`): ``"peak"``, :func:`refine_peak_2d`; ``"offset"``, the cells
    plus the offset head's map ``offset_map`` ``(B, 2, X, Y)`` at them, clamped to +-0.5 cell;
    ``"none"``, the cell centres. Only ``"offset"`` reads ``offset_map``.

    Raises:
        ValueError: an unknown ``refinement``, or ``"offset"`` without ``offset_map``.
    """
    if refinement == "peak":
        return refine_peak_2d(heatmap, cells, xp)
    if refinement == "offset":
        if offset_map is None:
            raise ValueError("root_refinement: 'offset' needs the offset head (offset_head: true)")
        b, _, nx, ny = offset_map.shape
        flat = cells[..., 0] * ny + cells[..., 1]
        offset = xp.stack([xp.take_along_last(offset_map[:, c].reshape(b, nx * ny), flat) for c in range(2)], -1)
        return xp.as_float(cells, heatmap) + xp.clip(offset, -0.5, 0.5)
    if refinement == "none":
        return xp.as_float(cells, heatmap)
    raise ValueError(f"root_refinement: expected one of {list(ROOT_REFINEMENTS)}, got {refinement!r}")


def proposal_scores(values: Array, is_peak: Array, height_peak: Array, xp: ArrayOps = NUMPY) -> Array:
    """The proposals' scores: the bird's-eye peak ``values`` times the height maps' peaks
    ``height_peak`` (same shape), and -inf for the slots that hold no peak (``is_peak`` False:
    their value is -inf, :func:`top_k_peaks`)."""
    peak_value = xp.where(is_peak, values, 0.0)
    return xp.where(is_peak, peak_value * height_peak, float("-inf"))


def height_from_heatmap(heatmaps: Array, refine: bool, xp: ArrayOps = NUMPY) -> tuple[Array, Array]:
    """``(P, Z)`` raw 1D heatmaps -> fractional height bins ``(P,)`` (the integer argmax, or
    refined with :func:`refine_peak_1d`) and peak values ``(P,)``."""
    peak, index = xp.max_last(heatmaps)
    if not refine:
        return xp.as_float(index, heatmaps), peak
    return refine_peak_1d(heatmaps, index, xp), peak


def soft_argmax_2d(maps: Array, beta: float = 100.0, xp: ArrayOps = NUMPY) -> tuple[Array, Array]:
    """Expected index of ``softmax(beta * map)`` over the last two dimensions (docs/METHOD.md §5).

    Args:
        maps: ``(..., H, W)`` raw maps.
        beta: inverse temperature (the reference uses 100 on raw network outputs).
        xp: the array library's primitives.

    Returns:
        ``coords`` ``(..., 2)``: fractional (row, column) indices, i.e. along dims -2 and -1,
        and ``peak`` ``(...)``: the largest probability of each softmax (the reference's
        per-joint confidence).
    """
    h, w = maps.shape[-2:]
    lead = tuple(maps.shape[:-2])
    flat = xp.softmax_last(maps.reshape(*lead, h * w), beta)
    probs = flat.reshape(*lead, h, w)
    rows, cols = xp.arange(h, probs), xp.arange(w, probs)
    coords = xp.stack([(probs.sum(-1) * rows).sum(-1), (probs.sum(-2) * cols).sum(-1)], -1)
    return coords, xp.max_last(flat)[0]


def fuse_planes(plane_coords: Array, weights: Array, xp: ArrayOps = NUMPY) -> Array:
    """Per-axis weighted mean of the two planes that contain each axis (docs/METHOD.md §5).

    Args:
        plane_coords: ``(..., 3, J, 2)`` world coordinates predicted on the xy, xz and yz planes.
        weights: ``(..., 3, J)`` positive confidences of each plane's prediction.
        xp: the array library's primitives.

    Returns:
        ``(..., J, 3)``: x = (w_xy x_xy + w_xz x_xz) / (w_xy + w_xz), and likewise y from xy and
        yz, z from xz and yz.

    Raises:
        ValueError: the shapes do not fit.
    """
    if plane_coords.shape[-3] != 3 or plane_coords.shape[-1] != 2 or tuple(weights.shape) != tuple(plane_coords.shape[:-1]):
        raise ValueError(f"plane_coords, weights: expected (..., 3, J, 2) and (..., 3, J), got "
                         f"{tuple(plane_coords.shape)} and {tuple(weights.shape)}")
    axes = []
    for axis in range(3):
        (p, i), (q, k) = [(plane, pair.index(axis)) for plane, pair in enumerate(PLANE_AXES) if axis in pair]
        wp, wq = weights[..., p, :], weights[..., q, :]
        axes.append((wp * plane_coords[..., p, :, i] + wq * plane_coords[..., q, :, k]) / (wp + wq))
    return xp.stack(axes, -1)
