"""Where a rig can see: per bird's-eye cell maps of camera coverage.

With ``ModelConfig.coverage_input`` the detector (HDN 2D) sees these maps beside the bird's-eye
evidence. A model trained on random rigs cannot otherwise know where a rig's evidence is thin
(a spot seen by one camera gives a ray, not a peak); a model trained on one rig learns it.

The maps come from the volume core itself (:meth:`fastervoxelpose.volume.VolumeBuilder.coverage`):
the mean-aggregated volume of heatmaps that are 1 on the image and 0 on the letterbox padding
(:meth:`HeatmapGeometry.image_mask`) holds, at every voxel, the share of the views whose image
it lands in (fractional at image borders, from the bilinear taps), so "seen" means exactly what
the back-projection does.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .geometry import HeatmapGeometry

__all__ = ["COVERAGE_CHANNELS", "coverage_maps", "image_masks"]

#: Channels of :func:`coverage_maps`.
COVERAGE_CHANNELS = 2


def image_masks(views: Sequence[HeatmapGeometry]) -> np.ndarray:
    """``(V, h, w, 1)`` float32 channel-last heatmaps, one per view: 1 on the image, 0 on the
    letterbox padding; their mean-aggregated volume is what :func:`coverage_maps` reads."""
    return np.ascontiguousarray(np.stack([view.image_mask() for view in views])[..., None])


def coverage_maps(mask_volume: np.ndarray, views: int) -> np.ndarray:
    """``(2, X, Y)`` float32 maps from the mean-aggregated volume ``(X, Y, Z)`` of the views'
    image masks (see the module docstring).

    Channel 0: the mean over the column of the share of views that see a voxel (the scale that
    a person's evidence can reach there). Channel 1: the share of the column's voxels seen by at
    least two views (where 3D evidence is a peak rather than a ray)."""
    volume = np.asarray(mask_volume, dtype=np.float64)
    if volume.ndim != 3:
        raise ValueError(f"mask_volume: expected (X, Y, Z), got shape {volume.shape}")
    if not isinstance(views, int) or views < 1:
        raise ValueError(f"views: expected a positive integer, got {views!r}")
    share = volume.mean(axis=-1)
    multi = np.clip(volume * views - 1.0, 0.0, 1.0).mean(axis=-1)
    return np.stack([share, multi]).astype(np.float32)
