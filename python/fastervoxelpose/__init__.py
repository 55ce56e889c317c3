"""fastervoxelpose: real-time multi-view multi-person 3D human pose estimation (Faster VoxelPose).

Public surface: cameras (:class:`Camera`, :class:`CameraRig`), the capture :class:`Space`, the
per-view :class:`HeatmapGeometry`, the volume core (:class:`VolumeBuilder`, :class:`PersonPlanes`)
and the model (:class:`FasterVoxelPose` built from a :class:`ModelConfig`, returning
:class:`PoseOutput`; :class:`PoseTargets` for training)."""

from .cameras import Camera, CameraRig
from .config import ModelConfig
from .geometry import HeatmapGeometry
from .models import FasterVoxelPose, PoseOutput, PoseTargets
from .space import Space
from .volume import PersonPlanes, VolumeBuilder

__all__ = ["Camera", "CameraRig", "HeatmapGeometry", "Space", "VolumeBuilder", "PersonPlanes", "FasterVoxelPose",
           "ModelConfig", "PoseOutput", "PoseTargets"]
__version__ = "0.1.0"
