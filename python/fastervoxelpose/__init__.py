"""fastervoxelpose: real-time multi-view multi-person 3D human pose estimation (Faster VoxelPose).

Public surface: cameras (:class:`Camera`, :class:`CameraRig`), the capture :class:`Space`, the
per-view :class:`HeatmapGeometry`, the volume core (:class:`VolumeBuilder`, :class:`PersonPlanes`)
and the model (:class:`FasterVoxelPose` built from a :class:`ModelConfig`, returning
:class:`PoseOutput`; :class:`PoseTargets` for training); the Rust core's threads
(:func:`set_num_threads`, :func:`get_num_threads`, the :func:`num_threads` context manager).

The torch-backed names load on first use, so that ``fastervoxelpose.onnx_backend`` runs
without PyTorch installed."""

from typing import Any

from .cameras import Camera, CameraRig
from .config import ModelConfig
from .geometry import HeatmapGeometry
from .space import Space

__all__ = ["Camera", "CameraRig", "HeatmapGeometry", "Space", "VolumeBuilder", "PersonPlanes", "FasterVoxelPose",
           "ModelConfig", "PoseOutput", "PoseTargets", "Pipeline", "PipelineResult", "PoseTracker", "TrackerConfig",
           "set_num_threads", "get_num_threads", "num_threads"]
__version__ = "0.1.0"

_LAZY = {"FasterVoxelPose": ".models", "PoseOutput": ".models", "PoseTargets": ".models",
         "VolumeBuilder": ".volume", "PersonPlanes": ".volume", "Pipeline": ".pipeline", "PipelineResult": ".pipeline",
         "PoseTracker": ".tracking", "TrackerConfig": ".tracking",
         "set_num_threads": ".parallel", "get_num_threads": ".parallel", "num_threads": ".parallel"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'fastervoxelpose' has no attribute {name!r}")
