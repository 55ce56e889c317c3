"""Heatmap input handling: numpy or torch, ``(V, H, W, J)`` or ``(V, J, H, W)``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

Layout = Literal["auto", "channel_last", "channel_first"]


@dataclass(frozen=True)
class HeatmapInput:
    """Heatmaps as the caller gave them, with the layout resolved."""

    data: np.ndarray | torch.Tensor
    channel_last: bool
    is_torch: bool

    @property
    def joints(self) -> int:
        return int(self.data.shape[3] if self.channel_last else self.data.shape[1])


def resolve_heatmaps(heatmaps: Any, num_views: int, heatmap_size: tuple[int, int], layout: Layout) -> HeatmapInput:
    """Checks type, dtype, rank, view count and spatial size, and decides the layout."""
    if isinstance(heatmaps, torch.Tensor):
        is_torch, dtype_ok = True, heatmaps.dtype in (torch.float32, torch.float64)
    elif isinstance(heatmaps, np.ndarray):
        is_torch, dtype_ok = False, heatmaps.dtype in (np.float32, np.float64)
    else:
        raise ValueError(f"heatmaps: expected a numpy array or torch tensor, got {type(heatmaps).__name__}")
    if not dtype_ok:
        raise ValueError(f"heatmaps: expected float32 values, got {heatmaps.dtype}")
    w, h = heatmap_size
    shape = tuple(heatmaps.shape)
    expected = f"(V={num_views}, H={h}, W={w}, J) or (V={num_views}, J, H={h}, W={w})"
    if len(shape) != 4:
        raise ValueError(f"heatmaps: expected 4 dimensions {expected}, got shape {shape}")
    if shape[0] != num_views:
        raise ValueError(f"heatmaps: expected {num_views} views (one per rig camera) in {expected}, got shape {shape}")
    is_last = shape[1:3] == (h, w) and shape[3] > 0
    is_first = shape[2:4] == (h, w) and shape[1] > 0
    if layout == "auto":
        if is_last and is_first:
            raise ValueError(f"heatmaps: shape {shape} is ambiguous; pass layout='channel_last' or 'channel_first'")
        if not (is_last or is_first):
            raise ValueError(f"heatmaps: expected {expected}, got shape {shape}")
        channel_last = is_last
    elif layout in ("channel_last", "channel_first"):
        channel_last = layout == "channel_last"
        if not (is_last if channel_last else is_first):
            raise ValueError(f"heatmaps: expected {expected.split(' or ')[0 if channel_last else 1]} for "
                             f"layout={layout!r}, got shape {shape}")
    else:
        raise ValueError(f"layout: expected 'auto', 'channel_last' or 'channel_first', got {layout!r}")
    return HeatmapInput(heatmaps, channel_last, is_torch)


def as_float32_numpy(hm: HeatmapInput) -> np.ndarray:
    """The heatmaps as a C-contiguous float32 numpy array in the caller's layout (no copy for a
    contiguous float32 array or CPU tensor; the Rust core transposes a channel-first one itself
    while preparing it)."""
    if hm.data.dtype not in (np.float32, torch.float32):
        raise ValueError(f"heatmaps: the rust backend takes float32, got {hm.data.dtype}; convert with "
                         ".astype(np.float32) / .float()")
    data = hm.data.detach().cpu().numpy() if isinstance(hm.data, torch.Tensor) else hm.data
    return np.ascontiguousarray(data)


def as_channel_first_tensor(hm: HeatmapInput, device: torch.device | None) -> torch.Tensor:
    """``(V, J, H, W)`` tensor on ``device`` (the input's device when None)."""
    data = hm.data if isinstance(hm.data, torch.Tensor) else torch.from_numpy(np.asarray(hm.data))
    if hm.channel_last:
        data = data.permute(0, 3, 1, 2)
    if device is not None:
        data = data.to(device)
    return data.contiguous()
