"""``narrowed_state_dict``: the warm start of a narrow model from a wide one's weights."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.io.checkpoints import narrowed_state_dict
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.rigs.formats import load_rig


def _config(width: int) -> ModelConfig:
    return ModelConfig.shelf(cube_voxels=16, detector_width=width, joint_width=width, weight_width=width,
                             coverage_input=True)


def _embedded(narrow: dict[str, torch.Tensor], wide: dict[str, torch.Tensor],
              place: dict[int, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A wide model that computes exactly what ``narrow`` does: the narrow channels at the indices
    ``place[wide count]``, every other channel dead (zero weights in and out, batch-norm scale and
    shift zero, unit variance)."""
    out = {}
    for key, target in wide.items():
        value = narrow[key]
        if value.dim() == 0:
            out[key] = value.clone()
            continue
        if key.endswith("running_var"):
            full = torch.ones_like(target)
        else:
            full = torch.zeros_like(target)
        index = [place[w] if n < w else torch.arange(w) for n, w in zip(value.shape, target.shape)]
        full[torch.meshgrid(*index, indexing="ij")] = value
        out[key] = full
    return out


def test_a_wide_model_with_dead_channels_narrows_to_exactly_the_live_ones():
    torch.manual_seed(0)
    narrow = FasterVoxelPose(_config(16)).eval()
    for m in narrow.modules():  # non-trivial batch norms, so that the scores pick the live channels
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.1, 0.1)
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 2.0)
    for p in narrow.parameters():
        if p.dim() > 1:
            p.data.normal_(0, 0.05)
    wide = FasterVoxelPose(_config(32)).eval()
    # scattered live channels, one set per channel count (the residual sums need no more)
    place = {w: torch.sort(torch.randperm(w)[:w // 2]).values for w in (16, 32, 64, 128)}
    wide.load_state_dict(_embedded(narrow.state_dict(), wide.state_dict(), place))
    rig = load_rig("builtin:shelf")
    w, h = narrow.config.heatmap_geometry.heatmap_size
    heatmaps = torch.rand(1, len(rig), narrow.config.num_joints, h, w, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        expected = wide(heatmaps, rig)
        torch.testing.assert_close(narrow(heatmaps, rig).bev_heatmap, expected.bev_heatmap, rtol=1e-4, atol=1e-4)  # exact embedding
        cut = FasterVoxelPose(_config(16)).eval()
        cut.load_state_dict(narrowed_state_dict(wide.state_dict(), cut.state_dict()))
        got = cut(heatmaps, rig)
    for key, value in narrow.state_dict().items():
        torch.testing.assert_close(cut.state_dict()[key], value, msg=key)
    torch.testing.assert_close(got.bev_heatmap, expected.bev_heatmap, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(got.poses, expected.poses, rtol=1e-4, atol=1e-2)


def test_narrowing_errors_name_what_differs():
    small, large = FasterVoxelPose(_config(16)).state_dict(), FasterVoxelPose(_config(32)).state_dict()
    with pytest.raises(ValueError, match="cannot be narrowed"):
        narrowed_state_dict(small, large)
    with pytest.raises(ValueError, match="expected the same keys"):
        narrowed_state_dict({k: v for k, v in large.items() if "offset_head" not in k}, small)
    other = FasterVoxelPose(dataclasses.replace(_config(16), offset_head=False)).state_dict()
    with pytest.raises(ValueError, match="expected the same keys"):
        narrowed_state_dict(large, other)
