"""The network's joint as a prior of the triangulation (``fastervoxelpose.refine.prior``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from fastervoxelpose.refine import RefineConfig
from fastervoxelpose.refine.prior import view_noise_px, with_prior
from fastervoxelpose.refine.triangulation import RigArrays, project_pixels, triangulate
from fastervoxelpose.rigs.formats import load_rig


def test_the_views_noise_is_the_median_residual_of_joints_three_views_see() -> None:
    views = np.array([[3, 3, 4, 2, 1],     # three joints with 3+ views: their own median
                      [3, 2, 2, 2, 0],     # one such joint: the frame's median
                      [2, 2, 2, 2, 2]])
    residual = np.array([[1.0, 2.0, 6.0, 40.0, 0.0],
                         [9.0, 30.0, 30.0, 30.0, np.nan],
                         [50.0, 50.0, 50.0, 50.0, 50.0]])
    np.testing.assert_allclose(view_noise_px(views, residual), [2.0, 4.0, 4.0])  # frame: median(1, 2, 6, 9)
    assert np.isnan(view_noise_px(views[:, :0] + 2, residual[:, :0])).all(), "no such joint: no measure"
    assert np.isnan(view_noise_px(np.full((2, 3), 2), np.ones((2, 3)))).all(), "two views always agree"


def test_with_prior_is_the_map_point_of_the_views_and_the_prior() -> None:
    """Against a slow reference (scipy's least squares on the whole objective, on the Pose2Sim
    rig with its lens distortion); no noise measure keeps the point; a tiny noise keeps the
    triangulated point; a tiny prior gives the prior."""
    rig = load_rig(Path(str(resources.files("fastervoxelpose").joinpath("data"))) / "demo" / "pose2sim"
                   / "Calib_qualisys.toml")
    cams = RigArrays.from_rig(rig)
    assert np.any(cams.dist), "the case needs a lens model"
    rng = np.random.default_rng(5)
    truth = np.array([[-600.0, -200.0, 1100.0], [-1300.0, 400.0, 400.0]])
    pixels, _ = project_pixels(cams, truth)
    used = np.zeros((2, len(rig)), bool)
    used[0, [0, 2]] = used[1, [1, 3]] = True                                     # two views each
    noisy = np.where(used[..., None], pixels + rng.normal(0, 3.0, pixels.shape), np.nan)
    tri = triangulate(cams, noisy, used.astype(float), 1e9, steps=10)
    assert (tri.used == used).all()
    prior = truth + rng.normal(0, 40.0, truth.shape)
    noise, prior_mm = np.array([3.0, 3.0]), 50.0
    ours = with_prior(cams, tri.points, used, prior, noise, prior_mm)
    for i in range(2):
        def residuals(x: np.ndarray) -> np.ndarray:
            px, _ = project_pixels(cams, x[None])
            return np.concatenate([((px[0, used[i]] - noisy[i, used[i]]) / noise[i]).ravel(),
                                   (x - prior[i]) / prior_mm])
        reference = least_squares(residuals, tri.points[i], xtol=1e-12, ftol=1e-12).x
        np.testing.assert_allclose(ours[i], reference, atol=0.05)
        assert np.linalg.norm(ours[i] - tri.points[i]) > 0.1, "the prior moves a noisy two-view joint"
    np.testing.assert_array_equal(with_prior(cams, tri.points, used, prior, np.array([np.nan, 0.0]), prior_mm),
                                  tri.points)
    np.testing.assert_allclose(with_prior(cams, tri.points, used, prior, np.full(2, 1e-6), prior_mm), tri.points,
                               atol=1e-6)
    np.testing.assert_allclose(with_prior(cams, tri.points, used, prior, noise, 1e-4), prior, atol=1e-3)


def test_the_prior_brings_noisy_two_view_joints_nearer_the_truth() -> None:
    """Many joints, each seen by two views with pixel noise, and a network estimate 40 mm off:
    the MAP points are nearer the truth than either the triangulated points or the network's."""
    rig = load_rig("builtin:shelf")
    cams = RigArrays.from_rig(rig)
    rng = np.random.default_rng(11)
    truth = np.array([0.0, 0.0, 900.0]) + rng.uniform(-1200, 1200, (300, 3)) * [1, 1, 0.6]
    pixels, _ = project_pixels(cams, truth)
    used = np.zeros((300, len(rig)), bool)
    for i in range(300):
        used[i, rng.choice(len(rig), 2, replace=False)] = True
    noisy = np.where(used[..., None], pixels + rng.normal(0, 4.0, pixels.shape), np.nan)
    tri = triangulate(cams, noisy, used.astype(float), 1e9, steps=10)
    network = truth + rng.normal(0, 40.0, truth.shape)
    fused = with_prior(cams, tri.points, used, network, np.full(300, 4.0), 40.0)
    error = {name: np.linalg.norm(p - truth, axis=1).mean() for name, p in
             (("triangulated", tri.points), ("network", network), ("fused", fused))}
    assert error["fused"] < 0.9 * min(error["triangulated"], error["network"]), error


def test_prior_mm_is_checked() -> None:
    with pytest.raises(ValueError, match="prior_mm"):
        RefineConfig(prior_mm=-1.0)
    assert RefineConfig(prior_mm=0.0).prior_mm == 0.0
