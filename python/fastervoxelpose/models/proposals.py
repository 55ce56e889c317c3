"""Proposals from the detection network's outputs (docs/METHOD.md §4.3-§4.5), on torch tensors:
:mod:`fastervoxelpose.core.array_ops` holds the operations (one implementation for the model and
the torch-free ONNX path).

Everything here works in voxel indices of the capture space; the model converts to world mm.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..core import array_ops
from .ops import TORCH

__all__ = ["Peaks", "top_k_peaks", "refine_peak_1d", "proposal_xy", "proposal_scores", "height_from_heatmap"]


class Peaks(NamedTuple):
    """Top-K local maxima of ``(B, X, Y)`` maps: ``cells`` ``(B, K, 2)`` int64 ``(ix, iy)``,
    ``values`` ``(B, K)`` (raw map values) and ``is_peak`` ``(B, K)`` (False for slots filled
    when the map has fewer than K local maxima; their value is -inf)."""

    cells: torch.Tensor
    values: torch.Tensor
    is_peak: torch.Tensor


def top_k_peaks(heatmap: torch.Tensor, k: int) -> Peaks:
    """:func:`fastervoxelpose.core.array_ops.top_k_peaks` on torch tensors, as :class:`Peaks`."""
    return Peaks(*array_ops.top_k_peaks(heatmap, k, TORCH))


def refine_peak_1d(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """:func:`fastervoxelpose.core.array_ops.refine_peak_1d` on torch tensors."""
    return array_ops.refine_peak_1d(values, index, TORCH)


def proposal_xy(heatmap: torch.Tensor, cells: torch.Tensor, offset_map: torch.Tensor | None,
                refinement: str) -> torch.Tensor:
    """:func:`fastervoxelpose.core.array_ops.proposal_xy` on torch tensors."""
    return array_ops.proposal_xy(heatmap, cells, offset_map, refinement, TORCH)


def proposal_scores(values: torch.Tensor, is_peak: torch.Tensor, height_peak: torch.Tensor) -> torch.Tensor:
    """:func:`fastervoxelpose.core.array_ops.proposal_scores` on torch tensors."""
    return array_ops.proposal_scores(values, is_peak, height_peak, TORCH)


def height_from_heatmap(heatmaps: torch.Tensor, refine: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`fastervoxelpose.core.array_ops.height_from_heatmap` on torch tensors."""
    return array_ops.height_from_heatmap(heatmaps, refine, TORCH)
