"""The Faster VoxelPose networks and the end-to-end model."""

from .faster_voxelpose import FasterVoxelPose, PoseOutput
from .losses import LossConfig, LossWeights, PoseTargets
from .networks import BirdsEyeNet, BirdsEyeOutput, HeightNet, PlaneNet, WeightNet
from .ops import fuse_planes, soft_argmax_2d
from .proposals import height_from_heatmap, refine_peak_1d, top_k_peaks

__all__ = ["FasterVoxelPose", "PoseOutput", "PoseTargets", "LossConfig", "LossWeights", "BirdsEyeNet", "BirdsEyeOutput", "HeightNet",
           "PlaneNet", "WeightNet", "soft_argmax_2d", "fuse_planes", "top_k_peaks", "refine_peak_1d",
           "height_from_heatmap"]
