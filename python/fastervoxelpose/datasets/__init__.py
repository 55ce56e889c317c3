"""Datasets yielding multi-view frames with ground-truth poses in world mm (z up) and input
heatmaps from projected ground truth or from 2D detections."""

from .frame import Frame, heatmaps_from_poses
from .panoptic import PanopticSequence, panoptic_to_world_mm
from .shelf_campus import ShelfCampus, read_actors_gt

__all__ = ["Frame", "heatmaps_from_poses", "PanopticSequence", "panoptic_to_world_mm", "ShelfCampus",
           "read_actors_gt"]
