"""Heatmap input handling: numpy or torch, ``(V, H, W, J)`` or ``(V, J, H, W)``, optionally with
a leading batch axis; float32, or float16 / bfloat16 / float64 converted."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

Layout = Literal["auto", "channel_last", "channel_first"]

#: Accepted heatmap dtypes. The Rust core computes in float32 (others are converted on the CPU
#: first); the torch backend computes in float64 for float64 and in float32 otherwise.
_NUMPY_DTYPES = (np.float32, np.float64, np.float16)
_TORCH_DTYPES = (torch.float32, torch.float64, torch.float16, torch.bfloat16)
ACCEPTED_DTYPES_TEXT = "float32 (float16, bfloat16 and float64 are converted)"


@dataclass(frozen=True)
class HeatmapInput:
    """Heatmaps as the caller gave them, with the layout resolved: one frame ``(V, ...)`` or, with
    ``batched``, frames ``(B, V, ...)``."""

    data: np.ndarray | torch.Tensor
    channel_last: bool
    is_torch: bool
    batched: bool = False

    @property
    def joints(self) -> int:
        shape = self.data.shape[1:] if self.batched else self.data.shape
        return int(shape[3] if self.channel_last else shape[1])

    @property
    def dtype(self) -> np.dtype | torch.dtype:
        return self.data.dtype

    def frame(self, index: int) -> HeatmapInput:
        """Frame ``index`` of a batch (a view, no copy)."""
        return HeatmapInput(self.data[index], self.channel_last, self.is_torch)


def resolve_heatmaps(heatmaps: Any, num_views: int, heatmap_size: tuple[int, int], layout: Layout) -> HeatmapInput:
    """Checks type, dtype, rank, view count and spatial size, and decides the layout."""
    if isinstance(heatmaps, torch.Tensor):
        is_torch, dtype_ok = True, heatmaps.dtype in _TORCH_DTYPES
    elif isinstance(heatmaps, np.ndarray):
        is_torch, dtype_ok = False, heatmaps.dtype in _NUMPY_DTYPES
    else:
        raise ValueError(f"heatmaps: expected a numpy array or torch tensor, got {type(heatmaps).__name__}")
    if not dtype_ok:
        raise ValueError(f"heatmaps: expected {ACCEPTED_DTYPES_TEXT} values, got {heatmaps.dtype}")
    w, h = heatmap_size
    full_shape = tuple(heatmaps.shape)
    expected = f"(V={num_views}, H={h}, W={w}, J) or (V={num_views}, J, H={h}, W={w})"
    if len(full_shape) not in (4, 5):
        raise ValueError(f"heatmaps: expected 4 dimensions {expected}, or 5 with a leading batch axis, "
                         f"got shape {full_shape}")
    batched = len(full_shape) == 5
    if batched and full_shape[0] < 1:
        raise ValueError(f"heatmaps: expected a batch of at least one frame, got shape {full_shape}")
    shape = full_shape[1:] if batched else full_shape
    if shape[0] != num_views:
        raise ValueError(f"heatmaps: expected {num_views} views (one per rig camera) in {expected}, "
                         f"got shape {full_shape}")
    is_last = shape[1:3] == (h, w) and shape[3] > 0
    is_first = shape[2:4] == (h, w) and shape[1] > 0
    if layout == "auto":
        if is_last and is_first:
            raise ValueError(f"heatmaps: shape {full_shape} is ambiguous; pass layout='channel_last' or "
                             "'channel_first'")
        if not (is_last or is_first):
            raise ValueError(f"heatmaps: expected {expected}, got shape {full_shape}")
        channel_last = is_last
    elif layout in ("channel_last", "channel_first"):
        channel_last = layout == "channel_last"
        if not (is_last if channel_last else is_first):
            raise ValueError(f"heatmaps: expected {expected.split(' or ')[0 if channel_last else 1]} for "
                             f"layout={layout!r}, got shape {full_shape}")
    else:
        raise ValueError(f"layout: expected 'auto', 'channel_last' or 'channel_first', got {layout!r}")
    return HeatmapInput(heatmaps, channel_last, is_torch, batched)


def as_float32_numpy(hm: HeatmapInput) -> np.ndarray:
    """One frame as a C-contiguous float32 numpy array in the caller's layout, for the Rust core.
    No copy for a contiguous float32 array or CPU tensor; float16, bfloat16 and float64 are
    converted (one copy, on the CPU). The Rust core transposes a channel-first frame itself while
    preparing it. A tensor must be on the CPU (the caller checks, to name the backend)."""
    if isinstance(hm.data, torch.Tensor):
        tensor = hm.data.detach()
    elif hm.data.dtype == np.float16 and hm.data.flags.writeable:  # torch warns on read-only arrays
        tensor = torch.from_numpy(hm.data)  # torch converts float16 ~6x faster than numpy
    else:
        return np.ascontiguousarray(hm.data.astype(np.float32, copy=False))
    return np.ascontiguousarray((tensor if tensor.dtype == torch.float32 else tensor.to(torch.float32)).numpy())


def torch_compute_dtype(dtype: np.dtype | torch.dtype) -> torch.dtype:
    """The torch backend's compute dtype for heatmaps of ``dtype``: float64 stays float64, the
    rest (float32, float16, bfloat16) run in float32, whose sampling grid is exact enough."""
    return torch.float64 if dtype in (np.float64, torch.float64) else torch.float32


def as_channel_first_tensor(hm: HeatmapInput) -> torch.Tensor:
    """One frame as a ``(V, J, H, W)`` tensor of the torch compute dtype, on the input's device
    (numpy: the CPU)."""
    data = hm.data if isinstance(hm.data, torch.Tensor) else torch.from_numpy(np.asarray(hm.data))
    if hm.channel_last:
        data = data.permute(0, 3, 1, 2)
    return data.to(torch_compute_dtype(hm.dtype)).contiguous()
