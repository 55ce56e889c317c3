"""Motion capture: BVH and ASF/AMC readers, forward kinematics to ``panoptic15`` / ``coco17``
joints in mm (z up) and a pose prior with plausibility-preserving augmentation."""

from .asf_amc import read_amc, read_asf
from .bvh import read_bvh
from .kinematics import CMU_UNIT_MM, Motion
from .landmarks import LANDMARKS, canonicalise, joint_map, landmarks_from_motion, landmarks_to_skeleton
from .prior import PosePrior, load_cmu_poses, within_limits

__all__ = ["read_amc", "read_asf", "read_bvh", "CMU_UNIT_MM", "Motion", "LANDMARKS", "canonicalise", "joint_map",
           "landmarks_from_motion", "landmarks_to_skeleton", "PosePrior", "load_cmu_poses", "within_limits"]
