"""Streaming inference: 2D evidence per frame in, 3D poses per frame out.

:func:`run_inference` runs the model frame by frame on the frames of a source
(:mod:`fastervoxelpose.io.sources`) and hands each :class:`~fastervoxelpose.io.results.FrameResult`
to its caller, typically a :class:`~fastervoxelpose.io.results.JsonlWriter`, which writes one whole
line per frame (a crash leaves every finished frame on disk, never half a line). ``id`` is a track
id from :class:`fastervoxelpose.tracking.tracker.PoseTracker` (:data:`STREAM_TRACKING`; ``null``
while a track is tentative, its first ``min_hits - 1`` frames, and with ``track=False``).

This module is also the one-stop import of streaming inference (and the old
``fastervoxelpose.inference``): it re-exports the sources, the result files and the model loading
it runs with (:data:`__all__`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np
import torch

from ..core.cameras import CameraRig
from ..io.results import FrameResult, JsonlWriter, Person, PoseArrays, read_jsonl
from ..io.sources import (KEYPOINT_SKELETONS, FrameInput, coco_frames, image_frames, match_folders, npz_frames,
                          openpose_frames, voxelpose_frames)
from ..models import FasterVoxelPose
from ..refine import Evidence, RefineConfig, Refiner, check_mode, frame_evidence
from ..tracking.tracker import PoseTracker, TrackerConfig, model_skeleton
from .loading import (ONNX_FILES, InferenceModel, adapt_model, checkpoint_path, load_model, load_onnx_model,
                      onnx_providers, rig_geometry)

__all__ = ["STREAM_TRACKING", "InferenceStats", "output_array", "frame_evidence_of", "frame_people", "run_inference",
           # re-exported: the sources, the result files and the loading of streaming inference
           "FrameInput", "KEYPOINT_SKELETONS", "match_folders", "openpose_frames", "coco_frames", "voxelpose_frames",
           "npz_frames", "image_frames", "Person", "FrameResult", "JsonlWriter", "read_jsonl", "PoseArrays",
           "InferenceModel", "checkpoint_path", "load_model", "ONNX_FILES", "onnx_providers", "load_onnx_model",
           "adapt_model", "rig_geometry"]

log = logging.getLogger(__name__)

#: The tracker settings of inference and :class:`~fastervoxelpose.runtime.pipeline.Pipeline`: the tracker's
#: defaults (``min_hits=3``: one-off false positives take no ids, a track's first two frames have
#: ``null`` ids; ``min_hits=1`` gives ids at once but more id switches, docs/TRACKING.md).
STREAM_TRACKING = TrackerConfig()

@dataclass
class InferenceStats:
    frames: int = 0
    people: int = 0
    input_s: float = 0.0   # reading files and rendering heatmaps
    model_s: float = 0.0   # the model's forward
    total_s: float = 0.0

    @property
    def fps(self) -> float:
        return self.frames / self.total_s if self.total_s > 0 else float("nan")

    def text(self) -> str:
        n = max(self.frames, 1)
        return (f"{self.frames} frames, {self.people} people in {self.total_s:.2f} s: {self.fps:.1f} frames/s "
                f"(input {1e3 * self.input_s / n:.1f} ms/frame, model {1e3 * self.model_s / n:.1f} ms/frame)")


# --- the loop ------------------------------------------------------------------------------------
def output_array(x: Any) -> np.ndarray:
    """A field of a model output as numpy: a torch tensor (any device; half precision as float32)
    of :class:`~fastervoxelpose.models.PoseOutput`, or an array of :class:`~fastervoxelpose.runtime.onnx.OnnxOutput`."""
    if isinstance(x, np.ndarray):
        return x
    t = x.detach().cpu()
    return (t.float() if t.is_floating_point() else t).numpy()


def frame_evidence_of(model: InferenceModel, item: Any) -> Evidence | None:
    """The 2D evidence of a frame for the refinement: a :class:`FrameInput`'s detections (keypoint
    sources), else its heatmaps (or ``item`` itself: heatmaps ``(V, H, W, J)`` or ``(V, J, H, W)``)
    in the model's heatmap geometry; None for anything else."""
    detections, source = (item.detections, item.source_skeleton) if isinstance(item, FrameInput) else (None, None)
    heatmaps = item.heatmaps if isinstance(item, FrameInput) else item
    J = model.config.num_joints
    if isinstance(heatmaps, torch.Tensor):
        heatmaps = heatmaps.detach().cpu().numpy()
    if isinstance(heatmaps, np.ndarray) and heatmaps.ndim == 4 and J in (heatmaps.shape[1], heatmaps.shape[-1]):
        heatmaps = heatmaps if heatmaps.shape[-1] == J else np.moveaxis(heatmaps, 1, -1)
    else:
        heatmaps = None
    return frame_evidence(model.config.skeleton, model.config.heatmap_geometry, heatmaps, detections, source)


def frame_people(model: InferenceModel, out: Any, tracker: PoseTracker | None,
                 frame: int | None = None, refiner: Refiner | None = None, evidence: Evidence | None = None,
                 refine: str = "full") -> list[Person]:
    """The valid people of a batch-of-one output, best first, with the tracker's ids; with a
    ``refiner`` and the frame's ``evidence``, verified and refined first (``refine``: ``"full"``,
    ``"verify"`` or ``"none"``, :mod:`fastervoxelpose.refine`)."""
    valid = output_array(out.valid[0])
    scores = output_array(out.scores[0])
    poses = output_array(out.poses[0])
    roots = output_array(out.roots[0])
    keep = [k for k in np.argsort(-scores) if valid[k]]
    confidence: list[np.ndarray | None] = [None] * len(keep)
    if refiner is not None and evidence is not None and refine != "none" and keep:
        result = refiner(poses[keep], scores[keep], evidence, refine)
        by_score = sorted(range(len(result)), key=lambda i: -float(result.scores[i]))  # people sorted by score
        keep = [keep[int(result.index[i])] for i in by_score]
        poses = poses.copy()
        poses[keep] = result.poses[by_score]
        confidence = [np.stack([result.views[i], result.residual_px[i]], axis=1) if result.refined else None
                      for i in by_score]
    ids: list[int | None]
    if isinstance(tracker, PoseTracker):
        ids = tracker.update(poses[keep].reshape(len(keep), poses.shape[-2], 3),
                             roots[keep].reshape(len(keep), 3), scores[keep], frame=frame)
    else:
        ids = [None] * len(keep)
    return [Person(ids[i], float(scores[k]), model.config.skeleton, poses[k], confidence[i])
            for i, k in enumerate(keep)]


def run_inference(model: InferenceModel, rig: CameraRig, frames: Iterable[FrameInput],
                  on_result: Callable[[FrameResult, FrameInput], None] | None = None,
                  track: bool = True, progress: Any = None,
                  tracker_config: TrackerConfig | None = None, tracker: PoseTracker | None = None,
                  refine: str = "full", refine_config: RefineConfig | None = None) -> InferenceStats:
    """Runs ``model`` (torch, or the ONNX networks in an :class:`OnnxModel`) on each frame as it
    arrives and calls ``on_result(result, frame_input)`` (which may keep ``result.output``, the
    :class:`PoseOutput` or :class:`OnnxOutput`, for pictures). The poses are verified and refined
    with each frame's 2D evidence (``refine``: ``"full"``, ``"verify"``, or ``"none"`` for the
    network's poses alone; ``refine_config``, :mod:`fastervoxelpose.refine`). ``track`` gives ids
    with a :class:`~fastervoxelpose.tracking.tracker.PoseTracker` (``tracker_config``, default
    :data:`STREAM_TRACKING`), or ``tracker`` when given (e.g. one that has seen earlier frames);
    frame numbers must then increase. Returns the timing statistics."""
    check_mode(refine)
    refiner = Refiner(rig, model.config.skeleton, refine_config) if refine != "none" else None
    stats = InferenceStats()
    if track and tracker is None:
        tracker = PoseTracker(model_skeleton(model.config.skeleton, model.config.num_joints),
                              tracker_config or STREAM_TRACKING)
    elif not track:
        tracker = None
    start = time.perf_counter()
    it = iter(frames)
    if isinstance(model, FasterVoxelPose):
        model.eval()
    while True:
        t0 = time.perf_counter()
        try:
            item = next(it)
        except StopIteration:
            break
        t1 = time.perf_counter()
        with torch.no_grad():
            out = model(item.heatmaps[None], rig)
        t2 = time.perf_counter()
        stats.input_s += t1 - t0
        stats.model_s += t2 - t1
        evidence = frame_evidence_of(model, item) if refiner is not None else None
        people = frame_people(model, out, tracker, item.frame, refiner, evidence, refine)
        result = FrameResult(item.frame, people, out)
        stats.frames += 1
        stats.people += len(result.people)
        if on_result is not None:
            on_result(result, item)
        if progress is not None:
            progress.update(1)
    stats.total_s = time.perf_counter() - start
    return stats


