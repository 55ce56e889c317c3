"""core/array_ops.py: the model operations, written once, give the same numbers on numpy
(the ONNX path) and on torch (the model), and the module runs without torch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fastervoxelpose.core import array_ops
from fastervoxelpose.models.ops import TORCH

PACKAGE_ROOT = Path(__file__).resolve().parents[2] / "python"


def both(fn, *arrays, **kwargs):
    """``fn`` on numpy and on torch, the torch results as numpy."""
    got_np = fn(*arrays, **kwargs, xp=array_ops.NUMPY)
    got_t = fn(*[torch.from_numpy(a) for a in arrays], **kwargs, xp=TORCH)
    as_np = (lambda t: t.numpy()) if isinstance(got_t, torch.Tensor) else (lambda ts: [t.numpy() for t in ts])
    return got_np, as_np(got_t)


def test_top_k_peaks_on_numpy_and_torch():
    rng = np.random.default_rng(0)
    heat = rng.standard_normal((3, 9, 7)).astype(np.float32)  # non-square, negative maxima too
    (cells, values, is_peak), (cells_t, values_t, is_peak_t) = both(array_ops.top_k_peaks, heat, k=20)
    assert np.array_equal(values, values_t) and np.array_equal(is_peak, is_peak_t)
    assert np.array_equal(cells[is_peak], cells_t[is_peak])  # the -inf fillers may tie in another order
    assert cells.dtype == np.int64 and is_peak.sum(1).min() < 20  # fewer maxima than slots: fillers
    flat = heat.reshape(3, -1)
    for b in range(3):  # each peak is its 3x3 neighbourhood's maximum, by the y-major flat split
        for (ix, iy), v in zip(cells[b][is_peak[b]], values[b][is_peak[b]]):
            assert v == flat[b, ix * 7 + iy] == heat[b, max(ix - 1, 0):ix + 2, max(iy - 1, 0):iy + 2].max()
    with pytest.raises(ValueError, match="k: expected"):
        array_ops.top_k_peaks(heat, 64)


@pytest.mark.parametrize("refine", [True, False])
def test_height_from_heatmap_on_numpy_and_torch(refine):
    rng = np.random.default_rng(1)
    maps = rng.random((40, 12)).astype(np.float32)
    maps[0, 0] = 5.0  # a peak on the first bin: not refined
    maps[1, 5:7] = 9.0  # a flat top over two bins: half-way between them
    (bins, peak), (bins_t, peak_t) = both(array_ops.height_from_heatmap, maps, refine=refine)
    np.testing.assert_array_equal(peak, peak_t)
    np.testing.assert_allclose(bins, bins_t, rtol=0, atol=1e-6)
    assert bins.dtype == np.float32 and bins[0] == 0.0 and bins[1] == (5.5 if refine else 5.0)
    assert np.all(np.abs(bins - maps.argmax(1)) <= 0.5)


def test_peak_refinement_2d_on_numpy_and_torch():
    """:func:`refine_peak_2d` and :func:`proposal_xy`: the same on both libraries; a sampled
    Gaussian's centre recovered within a few hundredths of a cell; border cells and flat
    neighbourhoods left at the cell centre; the three refinements and their errors."""
    nx, ny = 12, 9
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    centres = np.array([[3.3, 4.8], [8.45, 2.0], [6.0, 6.6]])
    heat = np.zeros((2, nx, ny), np.float32)
    for cx, cy in centres:
        heat[0] = np.maximum(heat[0], np.exp(-((gx - cx) ** 2 + (gy - cy) ** 2) / (2 * 1.5 ** 2)))
    heat[1, 0, 4] = 1.0                                        # a peak on the border: not refined along x
    heat[1, 0, 3] = heat[1, 0, 5] = 0.5                        # ... but along y (symmetric: 0)
    heat[1, 6, 6] = heat[1, 7, 6] = 1.0                        # a flat top: half-way along x
    cells = np.array([np.round(centres).astype(np.int64), [[0, 4], [6, 6], [6, 6]]])
    xy, xy_t = both(array_ops.refine_peak_2d, heat, cells)
    np.testing.assert_allclose(xy, xy_t, rtol=0, atol=1e-6)
    assert xy.dtype == np.float32 and np.abs(xy[0] - centres).max() < 0.05
    np.testing.assert_array_equal(xy[1], [[0.0, 4.0], [6.5, 6.0], [6.5, 6.0]])
    offset = np.full((2, 2, nx, ny), 0.8, np.float32)
    offset[0, :, 3, 5] = [0.25, -0.1]                          # at the first proposal's cell
    want = cells + np.float32(0.5)
    want[0, 0] = cells[0, 0] + [0.25, -0.1]
    got, got_t = both(array_ops.proposal_xy, heat, cells, offset, refinement="offset")
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(got, got_t)
    assert np.array_equal(array_ops.proposal_xy(heat, cells, None, "none"), cells.astype(np.float32))
    assert np.array_equal(array_ops.proposal_xy(heat, cells, offset, "peak"), xy)
    with pytest.raises(ValueError, match="offset head"):
        array_ops.proposal_xy(heat, cells, None, "offset")
    with pytest.raises(ValueError, match="root_refinement: expected one of"):
        array_ops.proposal_xy(heat, cells, None, "gauss")


def test_soft_argmax_and_fusion_on_numpy_and_torch():
    rng = np.random.default_rng(2)
    maps = rng.standard_normal((6, 5, 8, 10)).astype(np.float32)
    (coords, peak), (coords_t, peak_t) = both(array_ops.soft_argmax_2d, maps, beta=3.0)
    np.testing.assert_allclose(coords, coords_t, rtol=0, atol=1e-4)
    np.testing.assert_allclose(peak, peak_t, rtol=0, atol=1e-6)
    sharp, _ = array_ops.soft_argmax_2d(maps, beta=1e4)  # a hard argmax at a large beta
    best = maps.reshape(6, 5, -1).argmax(-1)
    np.testing.assert_allclose(sharp, np.stack([best // 10, best % 10], -1), atol=1e-3)
    planes = rng.uniform(-2000, 2000, (4, 3, 5, 2)).astype(np.float32)
    weights = rng.uniform(0.1, 1.0, (4, 3, 5)).astype(np.float32)
    fused, fused_t = both(array_ops.fuse_planes, planes, weights)
    np.testing.assert_array_equal(fused, fused_t)
    x = (weights[:, 0] * planes[:, 0, :, 0] + weights[:, 1] * planes[:, 1, :, 0]) / (weights[:, 0] + weights[:, 1])
    np.testing.assert_allclose(fused[..., 0], x, rtol=1e-6)
    with pytest.raises(ValueError, match="plane_coords, weights"):
        array_ops.fuse_planes(planes[:, :2], weights[:, :2])


def test_the_shared_ops_need_no_torch():
    code = ("import sys; from fastervoxelpose.core import array_ops; import numpy as np; "
            "array_ops.top_k_peaks(np.zeros((1, 4, 4), np.float32), 2); assert 'torch' not in sys.modules")
    done = subprocess.run([sys.executable, "-c", code], env={"PYTHONPATH": str(PACKAGE_ROOT), "PATH": "/usr/bin:/bin"},
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_proposal_scores_on_numpy_and_torch():
    """:func:`proposal_scores`: the peak value times the height peak, -inf where a slot holds no
    peak (whose value is -inf: no NaN from -inf x 0), float32 on both libraries."""
    values = np.array([[0.9, 0.4, -np.inf]], np.float32)
    is_peak = np.array([[True, True, False]])
    height = np.array([[0.5, 0.0, 0.7]], np.float32)
    got, got_t = both(array_ops.proposal_scores, values, is_peak, height)
    np.testing.assert_array_equal(got, np.array([[0.9 * 0.5, 0.0, -np.inf]], np.float32))
    np.testing.assert_array_equal(got, got_t)
    assert got.dtype == np.float32
