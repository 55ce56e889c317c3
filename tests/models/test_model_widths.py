"""Narrower networks (``ModelConfig.detector_width`` / ``joint_width``): the reference widths by
default, every layer halved at 16, saved and loaded with their config, bad widths refused."""

from __future__ import annotations

import pytest
import torch

from fastervoxelpose.io.checkpoints import load_checkpoint, save_checkpoint
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.models.networks import BirdsEyeNet, PlaneNet


def params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_default_widths_are_the_reference_networks():
    model = FasterVoxelPose(ModelConfig.shelf(cube_voxels=16))
    assert params(model.plane_net) == params(PlaneNet(17)) and params(model.birds_eye) == params(BirdsEyeNet(17))
    assert model.plane_net.trunk[0][0].out_channels == 16 and model.plane_net.output.in_channels == 32


def test_half_width_networks_run_and_round_trip(tmp_path):
    cfg = ModelConfig.shelf(cube_voxels=16, max_people=3, detector_width=16, joint_width=16, weight_width=16)
    model = FasterVoxelPose(cfg).eval()
    assert model.weight_net.features[0].out_channels == 16 and model.weight_net.score[0].out_features == 32
    # every trunk layer has half the channels: about a quarter of the weights
    assert 0.2 < params(model.plane_net.trunk) / params(PlaneNet(17).trunk) < 0.3
    assert 0.2 < params(model.birds_eye.trunk) / params(BirdsEyeNet(17).trunk) < 0.3
    planes = torch.rand(2, 17, 16, 16)
    assert model.plane_net(planes).shape == (2, 17, 16, 16)
    out = model.birds_eye(torch.rand(1, 17, 80, 80))
    assert out.heatmap.shape == (1, 80, 80) and out.size.shape == (1, 2, 80, 80)
    save_checkpoint(model, tmp_path / "narrow.safetensors")
    loaded = load_checkpoint(tmp_path / "narrow.safetensors")
    assert loaded.config == cfg and loaded.config.joint_width == 16
    torch.testing.assert_close(loaded.plane_net(planes), model.plane_net(planes))
    maps = torch.rand(2, 17, 16, 16)
    torch.testing.assert_close(loaded.weight_net(maps), model.weight_net(maps))


@pytest.mark.parametrize("width", [0, 15, 1.5])
def test_bad_widths_name_the_field(width):
    with pytest.raises(ValueError, match="joint_width: expected an even number"):
        ModelConfig.shelf(joint_width=width)
    with pytest.raises(ValueError, match="detector_width"):
        ModelConfig.shelf(detector_width=width)
    with pytest.raises(ValueError, match="weight_width"):
        ModelConfig.shelf(weight_width=width)
