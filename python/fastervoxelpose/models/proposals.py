"""Proposals from the detection network's outputs (docs/METHOD.md §4.3-§4.5).

Everything here works in voxel indices of the capture space; the model converts to world mm.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

__all__ = ["Peaks", "top_k_peaks", "refine_peak_1d", "height_from_heatmap"]


class Peaks(NamedTuple):
    """Top-K local maxima of ``(B, X, Y)`` maps: ``cells`` ``(B, K, 2)`` int64 ``(ix, iy)``,
    ``values`` ``(B, K)`` (raw map values) and ``is_peak`` ``(B, K)`` (False for slots filled
    when the map has fewer than K local maxima; their value is -inf)."""

    cells: torch.Tensor
    values: torch.Tensor
    is_peak: torch.Tensor


def top_k_peaks(heatmap: torch.Tensor, k: int) -> Peaks:
    """3x3 max-pool NMS (a cell is kept when it equals the max of its 3x3 neighbourhood), then
    the K largest kept cells of each map.

    The flat index ``f`` of an ``X x Y`` map splits as ``ix = f // Y``, ``iy = f % Y``: the
    reference splits with X, which is wrong for non-square grids (docs/METHOD.md §4.3).
    Non-maxima are set to -inf (the reference sets them to 0, which would rank them above
    negative raw maxima).
    """
    if heatmap.dim() != 3:
        raise ValueError(f"heatmap: expected (B, X, Y), got shape {tuple(heatmap.shape)}")
    b, nx, ny = heatmap.shape
    if not 1 <= k <= nx * ny:
        raise ValueError(f"k: expected 1 <= k <= {nx * ny} (cells of the map), got {k}")
    pooled = F.max_pool2d(heatmap[:, None], kernel_size=3, stride=1, padding=1)[:, 0]
    kept = torch.where(heatmap == pooled, heatmap, torch.full_like(heatmap, float("-inf")))
    values, flat = kept.flatten(1).topk(k, dim=1)
    cells = torch.stack([flat // ny, flat % ny], dim=-1)
    return Peaks(cells, values, torch.isfinite(values))


def refine_peak_1d(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Sub-bin position of a 1D peak: the vertex of the parabola through the peak bin and its two
    neighbours, clamped to +-0.5 bin; peaks on the first or last bin are not refined.

    Args:
        values: ``(P, Z)`` maps; index: ``(P,)`` int64 peak bins.

    Returns:
        ``(P,)`` fractional bin positions.
    """
    z = values.shape[-1]
    left = values.gather(-1, (index - 1).clamp(min=0)[:, None])[:, 0]
    centre = values.gather(-1, index[:, None])[:, 0]
    right = values.gather(-1, (index + 1).clamp(max=z - 1)[:, None])[:, 0]
    curvature = left - 2 * centre + right
    inner = (index > 0) & (index < z - 1) & (curvature < 0)
    delta = 0.5 * (left - right) / torch.where(inner, curvature, torch.ones_like(curvature))
    delta = torch.where(inner, delta.clamp(-0.5, 0.5), torch.zeros_like(delta))
    return index.to(values.dtype) + delta


def height_from_heatmap(heatmaps: torch.Tensor, refine: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """``(P, Z)`` raw 1D heatmaps -> fractional height bins ``(P,)`` (integer argmax, or refined
    with :func:`refine_peak_1d`) and peak values ``(P,)``."""
    peak, index = heatmaps.max(dim=-1)
    if not refine:
        return index.to(heatmaps.dtype), peak
    return refine_peak_1d(heatmaps, index), peak
