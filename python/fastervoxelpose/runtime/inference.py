"""Streaming inference, in one import: 2D evidence per frame in, 3D poses per frame out.

:func:`run_inference` (:mod:`fastervoxelpose.runtime.pipeline`, the one frame loop) runs the
model frame by frame on the frames of a source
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

from ..io.results import FrameResult, JsonlWriter, Person, PoseArrays, read_jsonl
from ..io.sources import (KEYPOINT_SKELETONS, FrameInput, coco_frames, image_frames, match_folders, npz_frames,
                          openpose_frames, voxelpose_frames)
from .loading import (ONNX_FILES, InferenceModel, adapt_model, checkpoint_path, load_model, load_onnx_model,
                      onnx_providers, rig_geometry)
from .pipeline import STREAM_TRACKING, InferenceStats, frame_evidence_of, frame_people, output_array, run_inference

__all__ = ["STREAM_TRACKING", "InferenceStats", "output_array", "frame_evidence_of", "frame_people", "run_inference",
           # from pipeline (the loop), io (the sources and result files) and loading
           "FrameInput", "KEYPOINT_SKELETONS", "match_folders", "openpose_frames", "coco_frames", "voxelpose_frames",
           "npz_frames", "image_frames", "Person", "FrameResult", "JsonlWriter", "read_jsonl", "PoseArrays",
           "InferenceModel", "checkpoint_path", "load_model", "ONNX_FILES", "onnx_providers", "load_onnx_model",
           "adapt_model", "rig_geometry"]

