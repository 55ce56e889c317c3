"""Coverage maps (the detector's view of where a rig can see) and the ``coverage_input`` model:
the maps against a brute-force projection count and across both volume backends, the widened
start weights computing exactly what the narrow ones did, and clear errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from fastervoxelpose.io.checkpoints import with_coverage_input
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.core.coverage import COVERAGE_CHANNELS, coverage_maps, image_masks
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.training.config import RandomRigs
from fastervoxelpose.rigs.formats import load_rig
from fastervoxelpose.training.data import random_rig
from fastervoxelpose.volume import VolumeBuilder
from fastervoxelpose.runtime.zoo import load_model


def projection_count(builder: VolumeBuilder) -> np.ndarray:
    """``(X, Y, Z)``: how many cameras see each voxel centre (the obvious reference)."""
    grid = np.stack(np.meshgrid(*(builder.space.axis_centres(a) for a in range(3)), indexing="ij"), -1)
    return builder.rig.project(grid.reshape(-1, 3))[1].sum(0).reshape(grid.shape[:3])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_coverage_counts_the_cameras_that_see_each_voxel(seed):
    base = ModelConfig.shelf().space
    setup = random_rig(RandomRigs(space_voxels_xy=[24, 40]), base, np.random.default_rng(seed))
    rust = VolumeBuilder(setup.rig, setup.space, setup.geometry)
    torch_builder = VolumeBuilder(setup.rig, setup.space, setup.geometry, backend="torch")
    maps = rust.coverage()
    assert maps.shape == (COVERAGE_CHANNELS, *setup.space.voxels[:2]) and maps.dtype == np.float32
    np.testing.assert_allclose(torch_builder.coverage(), maps, atol=1e-5)
    assert rust.coverage() is maps  # computed once per builder
    # The volume of the image masks counts the cameras; it differs from the projection count
    # only within a bilinear tap of an image border.
    seen_by = np.asarray(rust.volume(image_masks([setup.geometry] * len(setup.rig))))[0] * len(setup.rig)
    count = projection_count(rust)
    assert np.mean(np.abs(seen_by - count) < 1e-4) > 0.9
    assert np.all(np.abs(seen_by - count) <= 2 + 1e-4)  # a voxel on two cameras' borders
    np.testing.assert_allclose(maps[0], (count / len(setup.rig)).mean(-1), atol=0.1)
    np.testing.assert_allclose(maps[1], (count >= 2).mean(-1), atol=0.15)


def test_coverage_maps_of_a_known_volume():
    volume = np.zeros((2, 1, 4))
    volume[0, 0] = [0.0, 0.25, 0.5, 1.0]  # 4 views: seen by 0, 1, 2 and 4
    volume[1, 0] = 0.25
    maps = coverage_maps(volume, 4)
    np.testing.assert_allclose(maps[0, :, 0], [1.75 / 4, 0.25])
    np.testing.assert_allclose(maps[1, :, 0], [0.5, 0.0])
    with pytest.raises(ValueError, match=r"mask_volume: expected \(X, Y, Z\)"):
        coverage_maps(volume[0], 4)
    with pytest.raises(ValueError, match="views: expected a positive integer"):
        coverage_maps(volume, 0)


def test_widened_start_weights_compute_what_the_narrow_ones_did():
    narrow = load_model("shelf").eval()
    cfg = dataclasses.replace(narrow.config, coverage_input=True, cube_voxels=32)
    narrow.config = dataclasses.replace(narrow.config, cube_voxels=32)
    wide = FasterVoxelPose(cfg).eval()
    wide.load_state_dict(with_coverage_input(narrow.state_dict(), cfg))
    assert wide.birds_eye.trunk[0][0].weight.shape[1] == cfg.num_joints + COVERAGE_CHANNELS
    rig = load_rig("builtin:shelf")
    w, h = cfg.heatmap_geometry.heatmap_size
    hm = torch.rand(1, len(rig), cfg.num_joints, h, w, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        a, b = narrow(hm, rig), wide(hm, rig)
    torch.testing.assert_close(b.bev_heatmap, a.bev_heatmap)
    torch.testing.assert_close(b.poses, a.poses)
    # the coverage channels are wired in: weights on them change the detector's output
    with torch.no_grad():
        wide.birds_eye.trunk[0][0].weight[:, -COVERAGE_CHANNELS:] = 0.1
        assert not torch.allclose(wide(hm, rig).bev_heatmap, a.bev_heatmap)


def test_coverage_errors_name_the_argument():
    with pytest.raises(ValueError, match="coverage_input: needs aggregation 'mean'"):
        ModelConfig.shelf(coverage_input=True, aggregation="visible")
    with pytest.raises(ValueError, match="coverage_input: expected true or false"):
        ModelConfig.shelf(coverage_input="yes")
    shelf = ModelConfig.shelf()
    builder = VolumeBuilder(load_rig("builtin:shelf"), shelf.space, shelf.heatmap_geometry, aggregation="visible")
    with pytest.raises(ValueError, match="aggregation: coverage maps need 'mean'"):
        builder.coverage()
    state = load_model("shelf").state_dict()
    with pytest.raises(ValueError, match="config: expected coverage_input=True"):
        with_coverage_input(state, shelf)
    wide = ModelConfig.shelf(coverage_input=True)
    with pytest.raises(ValueError, match="input channels"):
        with_coverage_input(with_coverage_input(state, wide), wide)
