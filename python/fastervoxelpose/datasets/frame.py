"""One multi-view frame, and heatmaps from projected 3D poses (the reference's 'gt' source)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..core.cameras import CameraRig
from ..core.geometry import HeatmapGeometry
from ..core.heatmap_render import render_heatmaps


@dataclass(frozen=True)
class Frame:
    """``poses_mm`` ``(P, J, 3)`` world mm z up, ``visibility`` ``(P, J)`` in [0, 1] (the dataset's
    confidence; > 0.1 counts as visible in the Panoptic evaluation), ``person_ids`` ``(P,)``;
    ``detections`` per view ``(P_v, J_det, 3)`` 2D keypoints when the dataset has them."""

    frame: int
    poses_mm: np.ndarray
    visibility: np.ndarray
    person_ids: np.ndarray
    skeleton: str
    image_paths: tuple[str, ...] = ()
    detections: tuple[np.ndarray, ...] | None = None
    meta: dict = field(default_factory=dict)


def heatmaps_from_poses(poses_mm: np.ndarray, rig: CameraRig, geometries: Sequence[HeatmapGeometry],
                        visibility: np.ndarray | None = None, sigma: float = 3.0,
                        min_visibility: float = 0.0) -> np.ndarray:
    """Projects ``(P, J, 3)`` poses into every view and renders ``(V, H, W, J)`` float32 heatmaps.
    A joint is drawn when its visibility > ``min_visibility``, it is in front of the camera and it
    falls inside the image and the heatmap (docs/METHOD.md §9.2). Points behind a camera are never drawn."""
    poses_mm = np.asarray(poses_mm, dtype=np.float64)
    P, J, _ = poses_mm.shape
    vis = np.ones((P, J), dtype=bool) if visibility is None else np.asarray(visibility) > min_visibility
    pixels, visible = [], []
    for cam in rig:
        px, ok = cam.project(poses_mm.reshape(-1, 3)) if P else (np.zeros((0, 2)), np.zeros(0, bool))
        px = px.reshape(P, J, 2)
        visible.append(vis & ok.reshape(P, J))
        pixels.append(np.where(np.isfinite(px), px, np.nan))
    return render_heatmaps(pixels, geometries, sigma, visible=visible)
