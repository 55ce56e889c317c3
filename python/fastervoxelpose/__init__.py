"""fastervoxelpose: real-time multi-view multi-person 3D human pose estimation (Faster VoxelPose).

Public surface: cameras (:class:`Camera`, :class:`CameraRig`), the capture :class:`Space`, the
per-view :class:`HeatmapGeometry`, the volume core (:class:`VolumeBuilder`, :class:`PersonPlanes`)
and the model (:class:`FasterVoxelPose` built from a :class:`ModelConfig`, returning
:class:`PoseOutput`; :class:`PoseTargets` for training); the Rust core's threads
(:func:`set_num_threads`, :func:`get_num_threads`, the :func:`num_threads` context manager).

The torch-backed names load on first use, so that ``fastervoxelpose.runtime.onnx`` runs
without PyTorch installed."""

from typing import Any

from . import _moved
from .core.cameras import Camera, CameraRig
from .core.config import ModelConfig
from .core.geometry import HeatmapGeometry
from .core.space import Space

_moved.install()  # the import paths of the flat layout (docs/ARCHITECTURE.md)

__all__ = ["Camera", "CameraRig", "HeatmapGeometry", "Space", "VolumeBuilder", "PersonPlanes", "FasterVoxelPose",
           "ModelConfig", "PoseOutput", "PoseTargets", "Pipeline", "PipelineResult", "PoseTracker", "TrackerConfig",
           "set_num_threads", "get_num_threads", "num_threads"]
__version__ = "0.1.0"

_LAZY = {"FasterVoxelPose": ".models", "PoseOutput": ".models", "PoseTargets": ".models",
         "VolumeBuilder": ".volume", "PersonPlanes": ".volume",
         "Pipeline": ".runtime.pipeline", "PipelineResult": ".runtime.pipeline",
         "PoseTracker": ".tracking.tracker", "TrackerConfig": ".tracking.tracker",
         "set_num_threads": ".core.kernels", "get_num_threads": ".core.kernels", "num_threads": ".core.kernels"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'fastervoxelpose' has no attribute {name!r}")
