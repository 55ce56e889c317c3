"""Soft-argmax and the per-axis weighted fusion of the three plane predictions (docs/METHOD.md §5)."""

from __future__ import annotations

import torch

__all__ = ["soft_argmax_2d", "fuse_planes", "PLANE_AXES"]

#: World axes (0 = x, 1 = y, 2 = z) of the two image axes of each plane: xy, xz, yz.
PLANE_AXES = ((0, 1), (0, 2), (1, 2))


def soft_argmax_2d(maps: torch.Tensor, beta: float = 100.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Expected index of ``softmax(beta * map)`` over the last two dimensions.

    Args:
        maps: ``(..., H, W)`` raw maps.
        beta: inverse temperature (the reference uses 100 on raw network outputs).

    Returns:
        ``coords`` ``(..., 2)``: fractional (row, column) indices, i.e. along dims -2 and -1,
        and ``peak`` ``(...)``: the largest probability of each softmax (the reference's
        per-joint confidence).
    """
    h, w = maps.shape[-2:]
    probs = torch.softmax(beta * maps.flatten(-2).float(), dim=-1).reshape(*maps.shape[:-2], h, w)
    rows = torch.arange(h, dtype=probs.dtype, device=probs.device)
    cols = torch.arange(w, dtype=probs.dtype, device=probs.device)
    coords = torch.stack([(probs.sum(-1) * rows).sum(-1), (probs.sum(-2) * cols).sum(-1)], dim=-1)
    return coords, probs.flatten(-2).amax(-1)


def fuse_planes(plane_coords: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Per-axis weighted mean of the two planes that contain each axis.

    Args:
        plane_coords: ``(..., 3, J, 2)`` world coordinates predicted on the xy, xz and yz planes.
        weights: ``(..., 3, J)`` positive confidences of each plane's prediction.

    Returns:
        ``(..., J, 3)``: x = (w_xy x_xy + w_xz x_xz) / (w_xy + w_xz), and likewise y from xy and
        yz, z from xz and yz.
    """
    if plane_coords.shape[-3] != 3 or plane_coords.shape[-1] != 2 or weights.shape != plane_coords.shape[:-1]:
        raise ValueError(f"plane_coords, weights: expected (..., 3, J, 2) and (..., 3, J), got "
                         f"{tuple(plane_coords.shape)} and {tuple(weights.shape)}")
    axes = []
    for axis in range(3):
        (p, i), (q, k) = [(plane, pair.index(axis)) for plane, pair in enumerate(PLANE_AXES) if axis in pair]
        wp, wq = weights[..., p, :], weights[..., q, :]
        axes.append((wp * plane_coords[..., p, :, i] + wq * plane_coords[..., q, :, k]) / (wp + wq))
    return torch.stack(axes, dim=-1)
