"""After detection: stable person ids across frames (:mod:`.tracker`), temporal smoothing
(:mod:`.smoothing`) and per-track trajectories (:mod:`.trajectories`). The tracker's names are
importable from here too, as they were from the former ``fastervoxelpose.tracking`` module."""

from .tracker import PoseTracker, Track, TrackerConfig, model_skeleton

__all__ = ["PoseTracker", "TrackerConfig", "Track", "model_skeleton"]
