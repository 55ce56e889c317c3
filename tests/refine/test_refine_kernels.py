"""The Rust kernels of the refinement stage (``_core.project_pixels``, ``undistort_pixels``,
``triangulate_points``, ``heatmap_peaks``, ``keypoint_costs``, behind :mod:`fastervoxelpose.refine`)
against the vectorised numpy implementation they replaced, kept as the slow reference in
:mod:`fastervoxelpose.bench.refine_reference`: equal within
1e-6 mm (points) and 1e-9 px (pixels), with the same views used, on the Shelf, Panoptic and
Pose2Sim rigs (the last two with lens distortion), with outlier views, missing views and
heatmaps that hold several people."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose.core.cameras import CameraRig
from fastervoxelpose.core.geometry import HeatmapGeometry
from fastervoxelpose.core.heatmap_render import render_heatmaps
from fastervoxelpose.bench.refine_reference import (numpy_kernels, ref_heatmap_observations, ref_keypoint_costs,
                                                   ref_project, ref_triangulate, ref_undistort)
from fastervoxelpose.refine import KeypointEvidence, Refiner
from fastervoxelpose.refine.association import (HeatmapEvidence, flip_pairs, heatmap_observations, keypoint_costs,
                                                pose_pixels)
from fastervoxelpose.refine.triangulation import RigArrays, project_pixels, triangulate, undistort_pixels
from fastervoxelpose.rigs.formats import load_rig

PACKAGE_DATA = Path(str(resources.files("fastervoxelpose").joinpath("data")))
RIGS = ["shelf", "panoptic", "pose2sim"]
CENTRES = {"shelf": [0, 0, 900], "panoptic": [0, 0, 900], "pose2sim": [-900, 0, 900]}


def load(name: str) -> CameraRig:
    if name == "pose2sim":
        return load_rig(PACKAGE_DATA / "demo" / "pose2sim" / "Calib_qualisys.toml")
    return load_rig(f"builtin:{name}")


# --- scenes -------------------------------------------------------------------------------------
def observations(rig: CameraRig, centre: list[float], rng: np.random.Generator, n: int = 300
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points in the rig's space seen with 1.5 px noise, some views missing (NaN pixel, weight 0,
    or a NaN weight), a fifth with one view 40-120 px off (an outlier), a few with a view behind
    the camera's back (a wild pixel)."""
    points = np.asarray(centre, float) + rng.uniform(-900, 900, (n, 3))
    pixels, ok = rig.project(points)
    pixels, ok = pixels.transpose(1, 0, 2).copy(), ok.T
    pixels += rng.normal(0, 1.5, pixels.shape)
    weights = np.where(ok, rng.uniform(0.3, 1.0, ok.shape), 0.0)
    weights[rng.random(ok.shape) < 0.1] = 0.0
    pixels[rng.random(ok.shape) < 0.05] = np.nan
    weights[rng.random(ok.shape) < 0.02] = np.nan
    outlier = rng.random(n) < 0.2
    view = rng.integers(0, len(rig), n)
    pixels[outlier, view[outlier]] += rng.uniform(40, 120, (outlier.sum(), 2)) * rng.choice([-1, 1], (outlier.sum(), 2))
    return points, pixels, weights


@pytest.fixture(scope="module", params=RIGS)
def named_rig(request: pytest.FixtureRequest) -> tuple[str, CameraRig]:
    return request.param, load(request.param)


def test_projection_and_undistortion_equal_the_reference(named_rig: tuple[str, CameraRig],
                                                         rng: np.random.Generator) -> None:
    name, rig = named_rig
    cams = RigArrays.from_rig(rig)
    points = np.asarray(CENTRES[name], float) + rng.uniform(-3000, 3000, (200, 3))
    points[:3] = [cam.centre for cam in rig][:3]                      # on a camera: z = 0
    ours, z = project_pixels(cams, points)
    ref, ref_z = ref_project(cams, points)
    np.testing.assert_array_equal(np.isfinite(ours), np.isfinite(ref))
    np.testing.assert_allclose(ours, ref, atol=1e-9, rtol=1e-12)
    np.testing.assert_allclose(z, ref_z, atol=1e-9)
    W, H = rig[0].image_size
    pixels = rng.uniform([0, 0], [W, H], (100, len(rig), 2))
    pixels[5, 1, 0] = np.nan
    np.testing.assert_allclose(undistort_pixels(cams, pixels), ref_undistort(cams, pixels), atol=1e-12)


@pytest.mark.parametrize("steps", [1, 3])
def test_triangulation_equals_the_reference(named_rig: tuple[str, CameraRig], steps: int,
                                            rng: np.random.Generator) -> None:
    name, rig = named_rig
    cams = RigArrays.from_rig(rig)
    _, pixels, weights = observations(rig, CENTRES[name], rng)
    gate = rng.uniform(3.0, 12.0, weights.shape)
    ours = triangulate(cams, pixels, weights, gate, steps)
    points, used, residual, rms = ref_triangulate(cams, pixels, weights, gate, steps)
    assert used.any(axis=1).mean() > 0.5 and (~used & (np.nan_to_num(weights) > 0)).any(), "a scene with work"
    np.testing.assert_array_equal(ours.used, used)
    np.testing.assert_array_equal(np.isnan(ours.points), np.isnan(points))
    np.testing.assert_allclose(ours.points, points, atol=1e-6, rtol=0)          # mm
    np.testing.assert_allclose(ours.residual_px, residual, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ours.rms_px, rms, atol=1e-9, rtol=0)


def test_rig_arrays_pickle_and_copy_after_use(named_rig: tuple[str, CameraRig]) -> None:
    import copy
    import pickle
    cams = RigArrays.from_rig(named_rig[1])
    points = np.array([[100.0, -200.0, 900.0]])
    before = project_pixels(cams, points)[0]
    for clone in (pickle.loads(pickle.dumps(cams)), copy.deepcopy(cams)):
        np.testing.assert_array_equal(project_pixels(clone, points)[0], before)


def test_triangulation_checks_its_arguments(named_rig: tuple[str, CameraRig]) -> None:
    rig = named_rig[1]
    cams = RigArrays.from_rig(rig)
    V = len(rig)
    with pytest.raises(ValueError, match="pixels"):
        triangulate(cams, np.zeros((4, V + 1, 2)), np.ones((4, V + 1)), 5.0)
    with pytest.raises(ValueError, match="weights"):
        triangulate(cams, np.zeros((4, V, 2)), np.ones((3, V)), 5.0)
    empty = triangulate(cams, np.zeros((0, V, 2)), np.zeros((0, V)), 5.0)
    assert empty.points.shape == (0, 3) and empty.used.shape == (0, V)


def test_heatmap_peaks_equal_the_reference(rng: np.random.Generator) -> None:
    """Five people in the Shelf rig's heatmaps (some crossing each other's windows), the network's
    poses 60 mm off; windows from 2 to 25 heatmap pixels; a few joints off the image."""
    rig = load_rig("builtin:shelf")
    cams = RigArrays.from_rig(rig)
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    truth = np.array([0.0, 0, 900]) + rng.uniform(-1200, 1200, (5, 1, 3)) + rng.uniform(-400, 400, (5, 17, 3))
    views = []
    for cam in rig:
        px, ok = cam.project(truth.reshape(-1, 3))
        views.append(np.where(ok[:, None], px, np.nan).reshape(5, 17, 2))
    heatmaps = render_heatmaps(views, [geometry] * len(rig))
    heatmaps += rng.uniform(0, 0.05, heatmaps.shape).astype(np.float32)           # background clutter
    evidence = HeatmapEvidence(heatmaps, geometry, peak_offset=0.5)
    poses = truth + rng.normal(0, 35, truth.shape)
    poses[0, :3] += 4000                                                        # off the images
    proj, front, depth = pose_pixels(cams, poses)
    for window_mm, max_window in ((150.0, 10), (375.0, 25), (20.0, 2)):
        obs = heatmap_observations(proj, front, depth, cams, evidence, 0.15, window_mm, max_window)
        pixels, weights, keys = ref_heatmap_observations(proj, front, depth, cams, evidence, 0.15, window_mm,
                                                         max_window)
        assert (keys >= 0).mean() > 0.3
        np.testing.assert_array_equal(obs.keys, keys)
        np.testing.assert_array_equal(obs.weights, weights)
        np.testing.assert_allclose(obs.pixels, pixels, atol=1e-9, rtol=0)


@pytest.mark.parametrize("min_joints", [0, 4])
def test_keypoint_costs_equal_the_reference(min_joints: int, rng: np.random.Generator) -> None:
    """Eight people and the network's poses of six of them, 2D people with swapped legs or arms,
    missing joints, false positives and fewer people in some views; poses partly behind a camera."""
    rig = load_rig("builtin:shelf")
    cams = RigArrays.from_rig(rig)
    truth = np.array([0.0, 0, 900]) + rng.uniform(-1500, 1500, (8, 1, 3)) + rng.uniform(-500, 500, (8, 17, 3))
    views = []
    for v, cam in enumerate(rig):
        px, ok = cam.project(truth.reshape(-1, 3))
        det = np.concatenate([np.where(ok[:, None], px, 0.0), ok[:, None] * rng.uniform(0.2, 1, (len(ok), 1))],
                             axis=1).reshape(8, 17, 3)
        det[..., :2] += rng.normal(0, 3, det[..., :2].shape)
        det[rng.random((8, 17)) < 0.15, 2] = 0.0
        det[1, [11, 12, 13, 14, 15, 16]] = det[1, [12, 11, 14, 13, 16, 15]]     # legs swapped
        det[2, [5, 6]] = det[2, [6, 5]]                                           # shoulders swapped
        views.append(det[: 8 - v % 3])
    evidence = KeypointEvidence.from_detections(views, "coco17", "coco17")
    poses = truth[:6] + rng.normal(0, 40, truth[:6].shape)
    poses[5, :4] = rig[0].centre + [0, 0, 0.0]                                    # at a camera: behind it
    proj, front, _ = pose_pixels(cams, poses)
    pairs = flip_pairs("coco17")
    ours = keypoint_costs(proj, front, evidence, pairs, min_joints)
    ref = ref_keypoint_costs(proj, front, evidence, pairs, min_joints)
    assert np.isfinite(ref).mean() > 0.5 and (np.isinf(ref).any() or min_joints == 0)
    np.testing.assert_array_equal(np.isinf(ours), np.isinf(ref))
    np.testing.assert_allclose(ours, ref, atol=1e-12, rtol=1e-12)
    with pytest.raises(ValueError, match="pairs"):
        keypoint_costs(proj, front, evidence, np.array([[0, 99, 0]]), min_joints)


@pytest.mark.parametrize("kind", ["keypoints", "heatmaps"])
def test_the_refiner_gives_the_numpy_kernels_poses(kind: str, rng: np.random.Generator) -> None:
    """The whole stage on the Shelf rig (six people, 2D noise, the network 35 mm off): the same
    people kept, the same views per joint, the same refined joints within 1e-6 mm."""
    rig = load_rig("builtin:shelf")
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    standing = np.array([[0, 60, 1650], [-35, 80, 1680], [35, 80, 1680], [-80, 40, 1660], [80, 40, 1660],
                         [-190, 0, 1420], [190, 0, 1420], [-240, 0, 1150], [240, 0, 1150], [-260, 40, 900],
                         [260, 40, 900], [-110, 0, 950], [110, 0, 950], [-120, 20, 500], [120, 20, 500],
                         [-120, 0, 80], [120, 0, 80]], dtype=np.float64)
    places = np.concatenate([rng.uniform(-1800, 1800, (6, 2)), np.zeros((6, 1))], axis=1)
    truth = standing[None] + places[:, None]
    views = []
    for cam in rig:
        px, ok = cam.project(truth.reshape(-1, 3))
        px = px + rng.normal(0, 2.0, px.shape)
        seen = np.concatenate([np.where(ok[:, None], px, 0.0), ok[:, None].astype(float)], axis=1)
        views.append(seen.reshape(6, 17, 3))
    if kind == "keypoints":
        evidence = KeypointEvidence.from_detections(views, "coco17", "coco17")
    else:
        evidence = HeatmapEvidence(render_heatmaps([v[..., :2] for v in views], [geometry] * len(rig)), geometry,
                                   peak_offset=0.5)
    poses = np.concatenate([truth, truth[:1] + 40]) + rng.normal(0, 35, (7, 17, 3))  # and a duplicate
    scores = np.linspace(0.9, 0.4, 7)
    refiner = Refiner(rig, "coco17")
    ours = refiner(poses, scores, evidence)
    with numpy_kernels():
        ref = refiner(poses, scores, evidence)
    assert len(ref) >= 5 and (ref.views >= 2).mean() > 0.8
    np.testing.assert_array_equal(ours.index, ref.index)
    np.testing.assert_array_equal(ours.views, ref.views)
    np.testing.assert_allclose(ours.poses, ref.poses, atol=1e-6, rtol=0)
    np.testing.assert_allclose(ours.residual_px, ref.residual_px, atol=1e-6, rtol=0)
    from fastervoxelpose import refine
    assert refine.triangulate is triangulate, "numpy_kernels() puts the Rust kernels back"
