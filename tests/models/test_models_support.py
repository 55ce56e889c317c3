"""Support for the model tests (imported by the other test_models_* files). Tiny synthetic batches: Gaussian heatmaps at the projections of 3D poses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fastervoxelpose import HeatmapGeometry, Space
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.rigs.formats import load_panoptic

from conftest import PANOPTIC_HD5, data_path


def panoptic_rig():
    return load_panoptic(data_path("panoptic", "160906_band1", "calibration_160906_band1.json"), PANOPTIC_HD5)


def small_config(**overrides) -> ModelConfig:
    base = dict(space=Space((4000.0, 3000.0, 2000.0), (0.0, -500.0, 800.0), (32, 24, 8)),
                heatmap_geometry=HeatmapGeometry.letterbox((1920, 1080), (960, 512), (60, 32)),
                num_joints=4, skeleton="toy4", root_joints=(0,), cube_size_mm=2000.0, cube_voxels=16,
                max_people=4, min_score=0.0)
    base.update(overrides)
    return ModelConfig(**base)


def random_poses(rng: np.random.Generator, people: int, joints: int, centre=(0.0, -500.0)) -> np.ndarray:
    """``(people, joints, 3)``: roots spread over +-1.2 m around ``centre``, joints within 0.5 m."""
    roots = np.stack([rng.uniform(-1200, 1200, people) + centre[0], rng.uniform(-900, 900, people) + centre[1],
                      rng.uniform(800, 1100, people)], axis=-1)
    offsets = rng.uniform(-500, 500, (people, joints, 3))
    offsets[:, 0] = 0
    return roots[:, None] + offsets


def render_heatmaps(rig, geometry: HeatmapGeometry, poses: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    """``(V, J, h, w)`` float32: a Gaussian (sigma in heatmap px) at each joint's projection."""
    w, h = geometry.heatmap_size
    people, joints = poses.shape[:2]
    out = np.zeros((len(rig), joints, h, w), np.float32)
    ys, xs = np.mgrid[0:h, 0:w]
    for v, cam in enumerate(rig):
        pixels, ok = cam.project(poses.reshape(-1, 3))
        coords = geometry.image_to_heatmap_points(np.nan_to_num(pixels)).reshape(people, joints, 2)
        ok = ok.reshape(people, joints)
        for p in range(people):
            for j in range(joints):
                if ok[p, j]:
                    x, y = coords[p, j]
                    g = np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * sigma ** 2))
                    out[v, j] = np.maximum(out[v, j], g)
    return out


def batch(rig, config: ModelConfig, people: list[int], seed: int = 0):
    """Heatmaps ``(B, V, J, h, w)``, poses ``(B, M, J, 3)`` and counts for ``people[b]`` people."""
    rng = np.random.default_rng(seed)
    m = max(max(people), 1)
    poses = np.zeros((len(people), m, config.num_joints, 3), np.float32)
    maps = []
    for b, n in enumerate(people):
        p = random_poses(rng, n, config.num_joints)
        poses[b, :n] = p
        maps.append(render_heatmaps(rig, config.heatmap_geometry, p))
    return torch.from_numpy(np.stack(maps)), torch.from_numpy(poses), torch.tensor(people)


def test_rendered_heatmap_peaks_at_the_projection():
    rig, cfg = panoptic_rig(), small_config()
    pose = np.array([[[100.0, -400.0, 900.0]] * cfg.num_joints])
    maps = render_heatmaps(rig, cfg.heatmap_geometry, pose)
    pixels, ok = rig[0].project(pose[0, :1])
    assert ok[0]
    x, y = cfg.heatmap_geometry.image_to_heatmap_points(pixels)[0]
    row, col = np.unravel_index(maps[0, 0].argmax(), maps[0, 0].shape)
    assert abs(col - x) <= 0.5 and abs(row - y) <= 0.5
