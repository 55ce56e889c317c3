"""fastervoxelpose: real-time multi-view multi-person 3D human pose estimation (Faster VoxelPose).

Public surface: :class:`Camera`, :class:`CameraRig`, :class:`Space`, :class:`HeatmapGeometry` and
:class:`fastervoxelpose.volume.VolumeBuilder` (multi-view heatmaps -> voxel evidence)."""

from .cameras import Camera, CameraRig
from .geometry import HeatmapGeometry
from .space import Space
from .volume import PersonPlanes, VolumeBuilder

__all__ = ["Camera", "CameraRig", "HeatmapGeometry", "Space", "VolumeBuilder", "PersonPlanes"]
__version__ = "0.1.0"
