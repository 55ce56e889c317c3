"""Detected frames as inference input: each synchronised image set through a
:class:`~.detector.PoseDetector`, then the existing keypoint path (the detections rendered as the
model's heatmaps, :func:`fastervoxelpose.io.keypoints.heatmaps_from_keypoints`)."""

from __future__ import annotations

from typing import Iterator

import numpy as np

from ..core.geometry import HeatmapGeometry
from ..io.sources import FrameInput
from ..runtime.loading import InferenceModel
from ..io.keypoints import heatmaps_from_keypoints
from .detector import PoseDetector
from .reader import SyncedCameras

__all__ = ["detected_frames"]


def detected_frames(cameras: SyncedCameras, model: InferenceModel, detector: PoseDetector,
                    geometry: HeatmapGeometry, sigma: float = 3.0, min_score: float = 0.1,
                    first: int | None = None, last: int | None = None, limit: int | None = None,
                    keep_images: bool = False) -> tuple[int, Iterator[FrameInput]]:
    """(frame count, frames) of ``cameras``: per frame the detector's people of every view
    (``FrameInput.detections``, in ``detector.skeleton``) and their heatmaps in the model's
    skeleton; with ``keep_images`` also the images (RGB, ``FrameInput.images``) for the overlay
    and the Rerun recording."""
    import cv2

    frames = [f for f in cameras.frames if (first is None or f >= first) and (last is None or f <= last)]
    frames = frames[:limit] if limit is not None else frames

    def gen() -> Iterator[FrameInput]:
        for f, images in cameras.read(frames):
            views = [detector(im) for im in images]
            heatmaps = heatmaps_from_keypoints(views, [geometry] * len(views), detector.skeleton,
                                               model.config.skeleton, sigma=sigma, min_score=min_score)
            rgb = [cv2.cvtColor(im, cv2.COLOR_BGR2RGB) for im in images] if keep_images else None
            yield FrameInput(f, heatmaps.astype(np.float32, copy=False), views, detector.skeleton, rgb)
    return len(frames), gen()
