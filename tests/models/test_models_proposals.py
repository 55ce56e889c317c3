"""Proposals: NMS + top-K on non-square grids, sub-voxel x-y, sub-bin height, world positions."""

import numpy as np
import dataclasses

import pytest
import torch
from torch import nn

from fastervoxelpose.models import FasterVoxelPose, height_from_heatmap, refine_peak_1d, top_k_peaks
from fastervoxelpose.models.networks import BirdsEyeOutput

from test_models_support import batch, panoptic_rig, small_config


def hand_built_map(shape, peaks):
    heatmap = torch.zeros(1, *shape)
    for (ix, iy), value in peaks.items():
        heatmap[0, ix, iy] = value
        # a shoulder that NMS must suppress
        if ix + 1 < shape[0]:
            heatmap[0, ix + 1, iy] = value * 0.9
    return heatmap


@pytest.mark.parametrize("shape", [(32, 24), (24, 32), (20, 20)])
def test_top_k_finds_known_peaks_on_any_grid(shape):
    peaks = {(2, 3): 0.9, (17, 5): 0.8, (6, 19): 0.7, (19, 1): 0.6}
    found = top_k_peaks(hand_built_map(shape, peaks), 4)
    assert found.cells[0].tolist() == [list(c) for c in peaks]
    assert torch.allclose(found.values[0], torch.tensor(list(peaks.values())))
    assert bool(found.is_peak.all())


def test_top_k_marks_missing_peaks():
    ix, iy = torch.meshgrid(torch.arange(8.0), torch.arange(12.0), indexing="ij")
    cone = -((ix - 4) ** 2 + (iy - 9) ** 2).sqrt()[None]   # a single local maximum
    found = top_k_peaks(cone, 3)
    assert found.cells[0, 0].tolist() == [4, 9]
    assert found.is_peak[0].tolist() == [True, False, False]
    assert bool(torch.isinf(found.values[0, 1:]).all())
    with pytest.raises(ValueError, match="k: "):
        top_k_peaks(torch.zeros(1, 2, 2), 5)
    with pytest.raises(ValueError, match="heatmap"):
        top_k_peaks(torch.zeros(2, 2), 1)


def test_negative_raw_maxima_rank_above_suppressed_cells():
    heatmap = torch.full((1, 8, 8), -1.0)
    heatmap[0, 2, 2], heatmap[0, 6, 6] = -0.2, -0.3
    found = top_k_peaks(heatmap, 2)
    assert found.cells[0].tolist() == [[2, 2], [6, 6]]


def test_sub_bin_refinement_recovers_a_gaussian_peak():
    bins = torch.arange(20, dtype=torch.float64)
    for true in (5.0, 5.3, 7.49, 12.8):
        g = torch.exp(-(bins - true) ** 2 / (2 * 1.9 ** 2))[None]
        z, peak = height_from_heatmap(g, refine=True)
        assert abs(float(z) - true) < 0.08
        z_int, _ = height_from_heatmap(g, refine=False)
        assert float(z_int) == round(true)
    edge = torch.zeros(1, 20, dtype=torch.float64)
    edge[0, 0], edge[0, 1] = 1.0, 0.5
    assert float(refine_peak_1d(edge, torch.tensor([0]))) == 0.0


class FixedBirdsEye(nn.Module):
    """Stands in for the bird's-eye network: returns a fixed heatmap, box and offset map."""

    def __init__(self, heatmap, size, offset):
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))
        self.heatmap, self.size, self.offset = heatmap, size, offset

    def forward(self, bev):
        b = bev.shape[0]
        return BirdsEyeOutput(self.heatmap.expand(b, -1, -1), self.size.expand(b, -1, -1, -1),
                              self.offset.expand(b, -1, -1, -1))


def test_model_proposals_sit_at_hand_built_peaks_with_offsets():
    cfg = small_config(max_people=3, root_refinement="offset")   # 32 x 24 cells: non-square
    nx, ny, _ = cfg.space.voxels
    model = FasterVoxelPose(cfg).eval()
    peaks = {(3, 20): 0.9, (28, 2): 0.8, (15, 11): 0.7}
    heatmap = hand_built_map((nx, ny), peaks)
    size = torch.zeros(1, 2, nx, ny)
    offset = torch.zeros(1, 2, nx, ny)
    offset[0, :, 3, 20] = torch.tensor([0.25, -0.4])
    size[0, :, 28, 2] = torch.tensor([0.4, 0.3])
    model.birds_eye = FixedBirdsEye(heatmap, size, offset)
    rig = panoptic_rig()
    hm, _, _ = batch(rig, cfg, [1])
    out = model(hm, rig)
    space = cfg.space
    expected = np.array([[3.25, 19.6], [28, 2], [15, 11]])
    want = space.origin_mm[:2] + expected * space.spacing_mm[:2]
    assert np.allclose(out.roots[0, :, :2].numpy(), want, atol=1e-3)
    assert np.allclose(out.boxes[0, 1].numpy(), [800.0, 600.0])
    assert torch.allclose(out.scores[0] / torch.tensor(list(peaks.values())), out.height_heatmaps[0].amax(-1))


def test_sub_bin_height_refinement_gain_on_target_shaped_maps():
    """What refinement gains over the reference's integer bin on the reference grid (20 bins of
    105.26 mm, sigma 200 mm targets), with a little noise: the integer bin's error is about a
    quarter bin (26 mm), the refined one well under half of that."""
    from fastervoxelpose import Space
    from fastervoxelpose.models.losses import height_target
    torch.manual_seed(0)
    space = Space((8000.0, 8000.0, 2000.0), (0.0, -500.0, 800.0), (80, 80, 20))
    z0, dz = space.origin_mm[2], space.spacing_mm[2]
    z = torch.empty(20000).uniform_(z0 + 300, z0 + 1700)
    maps = height_target(z, space, 200.0) + 0.02 * torch.randn(20000, 20)
    errors = {}
    for refine in (False, True):
        bins, _ = height_from_heatmap(maps, refine)
        errors[refine] = float((z0 + bins * dz - z).abs().mean())
    assert 24 < errors[False] < 30
    assert errors[True] < 0.4 * errors[False]


def test_model_roots_sit_at_the_peaks_of_gaussian_root_maps():
    """The default ``root_refinement="peak"``: a Gaussian root map (the detector's target shape)
    centred off the cell centres gives the model's roots at the Gaussians' centres, to a few
    hundredths of a cell, where the cell centres (``"none"``) are up to half a cell off; and
    the (untrained, ~0) offset map is not used."""
    cfg = small_config(max_people=3)
    assert cfg.root_refinement == "peak"
    nx, ny, _ = cfg.space.voxels
    centres = np.array([[4.3, 18.8], [27.6, 3.45], [15.0, 11.2]])
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    heatmap = torch.zeros(1, nx, ny)
    for (cx, cy), value in zip(centres, (0.9, 0.8, 0.7)):
        g = value * np.exp(-((gx - cx) ** 2 + (gy - cy) ** 2) / (2 * 1.2 ** 2))
        heatmap = torch.maximum(heatmap, torch.as_tensor(g, dtype=torch.float32)[None])
    offset = torch.full((1, 2, nx, ny), 0.4)
    rig = panoptic_rig()
    hm, _, _ = batch(rig, cfg, [1])
    space = cfg.space
    want = space.origin_mm[:2] + centres * space.spacing_mm[:2]
    errors = {}
    for mode in ("peak", "none"):
        model = FasterVoxelPose(dataclasses.replace(cfg, root_refinement=mode)).eval()
        model.birds_eye = FixedBirdsEye(heatmap, torch.zeros(1, 2, nx, ny), offset)
        with torch.no_grad():
            roots = model(hm, rig).roots[0, :, :2].numpy()
        errors[mode] = np.abs(roots - want) / space.spacing_mm[:2]
    assert errors["peak"].max() < 0.06
    assert errors["none"].max() > 0.4
