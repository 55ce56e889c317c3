"""Fixtures shared by the runtime tests (imported by them): the Panoptic rig and a small random model with distinct outputs per frame."""

from __future__ import annotations

import pytest
import torch

from fastervoxelpose import FasterVoxelPose

from test_models_support import panoptic_rig, small_config


@pytest.fixture(scope="module")
def rig():
    return panoptic_rig()


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = FasterVoxelPose(small_config(min_score=-1.0))
    for mod in m.modules():  # distinct outputs per frame (the reference init is nearly constant)
        if hasattr(mod, "reset_parameters") and not isinstance(mod, torch.nn.BatchNorm2d | torch.nn.BatchNorm1d):
            mod.reset_parameters()
    return m.eval()
