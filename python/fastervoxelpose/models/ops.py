"""Soft-argmax and the per-axis weighted fusion of the three plane predictions (docs/METHOD.md §5),
on torch tensors: :mod:`fastervoxelpose.core.array_ops` holds them (one implementation for the
model and the torch-free ONNX path); :data:`TORCH` is torch's :class:`~fastervoxelpose.core.array_ops.ArrayOps`."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..core import array_ops
from ..core.array_ops import PLANE_AXES

__all__ = ["soft_argmax_2d", "fuse_planes", "PLANE_AXES", "TorchOps", "TORCH"]


class TorchOps:
    """:class:`~fastervoxelpose.core.array_ops.ArrayOps` for torch tensors (any device)."""

    def max_pool_3x3(self, maps: torch.Tensor) -> torch.Tensor:
        return F.max_pool2d(maps[:, None], kernel_size=3, stride=1, padding=1)[:, 0]

    def top_k(self, values: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        return values.topk(k, dim=1)

    def max_last(self, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        found = values.max(dim=-1)
        return found.values, found.indices

    def take_last(self, values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        return values.gather(-1, index[..., None])[..., 0]

    def take_along_last(self, values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        return values.gather(-1, index)

    def softmax_last(self, values: torch.Tensor, scale: float) -> torch.Tensor:
        return torch.softmax(scale * values.float(), dim=-1)

    def where(self, condition: torch.Tensor, a: torch.Tensor, b: torch.Tensor | float) -> torch.Tensor:
        return torch.where(condition, a, b if isinstance(b, torch.Tensor) else torch.full_like(a, b))

    def clip(self, values: torch.Tensor, low: float | None, high: float | None) -> torch.Tensor:
        return values.clamp(min=low, max=high)

    def stack(self, arrays: list[torch.Tensor], axis: int) -> torch.Tensor:
        return torch.stack(arrays, dim=axis)

    def arange(self, n: int, like: torch.Tensor) -> torch.Tensor:
        return torch.arange(n, dtype=like.dtype, device=like.device)

    def isfinite(self, values: torch.Tensor) -> torch.Tensor:
        return torch.isfinite(values)

    def as_float(self, index: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return index.to(like.dtype)


TORCH = TorchOps()


def soft_argmax_2d(maps: torch.Tensor, beta: float = 100.0) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`fastervoxelpose.core.array_ops.soft_argmax_2d` on torch tensors."""
    return array_ops.soft_argmax_2d(maps, beta, TORCH)


def fuse_planes(plane_coords: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """:func:`fastervoxelpose.core.array_ops.fuse_planes` on torch tensors."""
    return array_ops.fuse_planes(plane_coords, weights, TORCH)
