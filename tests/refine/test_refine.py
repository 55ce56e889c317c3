"""Multi-view verification and refinement (fastervoxelpose.refine): each kernel against a slow,
obvious reference, and the behaviour the issue asks for: association under left/right swaps,
missing views, occlusion and 2D false positives; the classic two-people-two-views ghost case;
perfect 2D input recovered to < 1 mm; lens distortion (the Pose2Sim and Panoptic rigs)."""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import look_at
from fastervoxelpose import Camera, CameraRig, HeatmapGeometry
from fastervoxelpose.bench.refine import per_point_triangulation
from fastervoxelpose.core.heatmap_render import render_heatmaps
from fastervoxelpose.refine import (HeatmapEvidence, KeypointEvidence, RefineConfig, Refiner, check_mode,
                                    refine_poses)
from fastervoxelpose.refine.association import flip_pairs
from fastervoxelpose.refine.gate import gate_proposals, root_support, torso_joints, views_imaging
from fastervoxelpose.refine.triangulation import RigArrays, triangulate, undistort_pixels
from fastervoxelpose.rigs.formats import load_rig
from fastervoxelpose.core.skeletons import get_skeleton

COCO = get_skeleton("coco17")
PACKAGE_DATA = Path(str(resources.files("fastervoxelpose").joinpath("data")))


def pose2sim_rig() -> CameraRig:
    return load_rig(PACKAGE_DATA / "demo" / "pose2sim" / "Calib_qualisys.toml")


def standing_person(x: float, y: float, height: float = 1.0, yaw: float = 0.0, arm: float = 0.0) -> np.ndarray:
    """A COCO-17 person (mm) standing at (x, y), scaled by ``height``, facing ``yaw``; ``arm``
    raises the left arm (a pose that differs between people)."""
    local = np.array([
        [0, 60, 1650], [-35, 80, 1680], [35, 80, 1680], [-80, 40, 1660], [80, 40, 1660],
        [-190, 0, 1420], [190, 0, 1420], [-240, 0, 1150 + arm], [240, 0, 1150], [-260, 40, 900 + 2 * arm],
        [260, 40, 900], [-110, 0, 950], [110, 0, 950], [-120, 20, 500], [120, 20, 500], [-120, 0, 80],
        [120, 0, 80]], dtype=np.float64) * [1, 1, height]
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return local @ rot.T + [x, y, 0]


def detections(rig: CameraRig, people: list[np.ndarray]) -> list[np.ndarray]:
    """Perfect 2D detections ``(P, 17, 3)`` per view (score 1 where the joint is in the image)."""
    out = []
    for cam in rig:
        rows = []
        for p in people:
            px, ok = cam.project(p)
            rows.append(np.concatenate([np.where(ok[:, None], px, 0.0), ok[:, None].astype(float)], axis=1))
        out.append(np.stack(rows) if rows else np.zeros((0, 17, 3)))
    return out


def evidence(views: list[np.ndarray]) -> KeypointEvidence:
    return KeypointEvidence.from_detections(views, "coco17", "coco17", 0.1)


def perturbed(pose: np.ndarray, rng: np.random.Generator, mm: float = 60.0) -> np.ndarray:
    """The network's estimate: the pose with ``mm``-sized joint errors."""
    return pose + rng.normal(0, mm / np.sqrt(3), pose.shape)


# --- triangulation kernels against slow references ----------------------------------------------
def reference_triangulate(rig: CameraRig, pixels: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """One point at a time, converged (:func:`fastervoxelpose.bench.refine.per_point_triangulation`)."""
    return per_point_triangulation(rig, pixels, weights, exact=True)


@pytest.mark.parametrize("name", ["shelf", "panoptic", "pose2sim"])
def test_undistortion_matches_opencv(name: str, rng: np.random.Generator) -> None:
    rig = pose2sim_rig() if name == "pose2sim" else load_rig(f"builtin:{name}")
    cams = RigArrays.from_rig(rig)
    if name != "shelf":
        assert np.any(cams.dist), "the distortion case needs a rig with a lens model"
    W, H = rig[0].image_size
    pixels = rng.uniform([0, 0], [W, H], (50, len(rig), 2))
    ours = undistort_pixels(cams, pixels)
    for v, cam in enumerate(rig):
        ref = cv2.undistortPoints(pixels[:, v].reshape(-1, 1, 2), cam.K, cam.dist,
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)).reshape(-1, 2)
        np.testing.assert_allclose(ours[:, v], ref, atol=1e-9)


@pytest.mark.parametrize("name", ["shelf", "panoptic", "pose2sim"])
def test_triangulation_matches_the_reference_and_recovers_perfect_points(name: str,
                                                                          rng: np.random.Generator) -> None:
    rig = pose2sim_rig() if name == "pose2sim" else load_rig(f"builtin:{name}")
    cams = RigArrays.from_rig(rig)
    centre = {"shelf": [0, 0, 900], "panoptic": [0, 0, 900], "pose2sim": [-900, 0, 900]}[name]
    points = np.asarray(centre, float) + rng.uniform(-800, 800, (40, 3))
    pixels, ok = rig.project(points)
    pixels, ok = pixels.transpose(1, 0, 2), ok.T
    points, pixels, ok = points[ok.sum(1) >= 2], pixels[ok.sum(1) >= 2], ok[ok.sum(1) >= 2]
    weights = ok * rng.uniform(0.5, 1.0, ok.shape)
    exact = triangulate(cams, np.where(ok[..., None], pixels, np.nan), weights, 5.0)
    assert np.abs(exact.points - points).max() < 1e-3, "perfect 2D must give the points back (< 1 um)"
    assert (exact.views == ok.sum(1)).all()
    noisy = pixels + rng.normal(0, 1.5, pixels.shape)
    ours = triangulate(cams, np.where(ok[..., None], noisy, np.nan), weights, 50.0, steps=8)
    ref = reference_triangulate(rig, noisy, weights)
    np.testing.assert_allclose(ours.points, ref, atol=1e-3)


def test_one_outlier_view_is_left_out(rng: np.random.Generator) -> None:
    rig = pose2sim_rig()
    cams = RigArrays.from_rig(rig)
    points = np.array([-900.0, 0, 900]) + rng.uniform(-500, 500, (30, 3))
    pixels, ok = rig.project(points)
    pixels, ok = pixels.transpose(1, 0, 2), ok.T
    keep = ok.sum(1) >= 3
    points, pixels, ok = points[keep], pixels[keep].copy(), ok[keep]
    bad = np.array([np.flatnonzero(o)[0] for o in ok])
    pixels[np.arange(len(bad)), bad] += [120.0, -80.0]                          # one view's detector is wrong
    tri = triangulate(cams, pixels, ok.astype(float), 6.0)
    assert np.abs(tri.points - points).max() < 1e-3
    assert not tri.used[np.arange(len(bad)), bad].any()
    assert (tri.residual_px[np.arange(len(bad)), bad] > 50).all(), "the left-out view's error is reported"
    two = ok.copy()
    two[:, 2:] = False                                                          # two views that disagree
    pts = triangulate(cams, pixels, (two & ok).astype(float), 6.0)
    disagree = (two & ok).sum(1) == 2
    assert np.isnan(pts.points[disagree & (bad < 2)]).all(), "two views that disagree give no point"


# --- association, verification and refinement on keypoints -------------------------------------
@pytest.fixture(scope="module")
def shelf_scene() -> tuple[CameraRig, list[np.ndarray]]:
    rig = load_rig("builtin:shelf")
    people = [standing_person(-600, -200, 1.0, 0.3), standing_person(700, 400, 1.08, 2.0, arm=300),
              standing_person(0, 900, 0.95, -1.0, arm=-150)]
    return rig, people


def assert_recovered(result, people: list[np.ndarray], tol_mm: float = 1.0) -> None:
    assert len(result) == len(people), f"expected {len(people)} people, got {len(result)}"
    for person in people:
        errors = [np.abs(p - person).max() for p in result.poses]
        assert min(errors) < tol_mm, f"a person is {min(errors):.2f} mm off"


def test_perfect_keypoints_are_recovered_below_one_millimetre(shelf_scene, rng: np.random.Generator) -> None:
    rig, people = shelf_scene
    candidates = np.stack([perturbed(p, rng) for p in people])
    result = refine_poses(candidates, np.array([0.9, 0.8, 0.7]), rig, evidence(detections(rig, people)), "coco17")
    assert_recovered(result, people)
    assert result.refined and (result.views >= 2).all()
    assert np.nanmax(result.residual_px) < 1e-3


def test_swapped_missing_occluded_and_false_positive_2d(shelf_scene, rng: np.random.Generator) -> None:
    rig, people = shelf_scene
    views = detections(rig, people)
    flip = list(COCO.flip)
    views[0][0] = views[0][0][flip]                                   # a whole left/right swap in one view
    legs = [11, 12, 13, 14, 15, 16]
    views[1][1][legs] = views[1][1][[12, 11, 14, 13, 16, 15]]         # swapped legs in another
    views[2] = views[2][[0, 2]]                                       # person 1 missed in view 2
    views[3][2, :8, 2] = 0.0                                          # person 2's upper body occluded in view 3
    ghost = standing_person(2500, -1500, 1.0)                         # a 2D false positive, one view only
    views[4] = np.concatenate([views[4], detections(rig, [ghost])[4][:, None][:, 0]])
    candidates = np.stack([perturbed(p, rng) for p in people] + [perturbed(ghost, rng)])
    result = refine_poses(candidates, np.array([0.9, 0.8, 0.7, 0.85]), rig, evidence(views), "coco17")
    assert_recovered(result, people)
    assert 3 in result.ghosts


def test_network_left_right_confusion_follows_the_2d_majority(shelf_scene, rng: np.random.Generator) -> None:
    rig, people = shelf_scene
    crossed = perturbed(people[0], rng, 20.0)[list(COCO.flip)]       # the network's labels mirrored
    result = refine_poses(crossed[None], np.array([0.9]), rig, evidence(detections(rig, people[:1])), "coco17")
    assert_recovered(result, people[:1])


def test_duplicates_are_merged(shelf_scene, rng: np.random.Generator) -> None:
    rig, people = shelf_scene
    candidates = np.stack([perturbed(people[0], rng), perturbed(people[0], rng), perturbed(people[1], rng)])
    result = refine_poses(candidates, np.array([0.9, 0.5, 0.8]), rig, evidence(detections(rig, people[:2])),
                          "coco17")
    assert_recovered(result, people[:2])
    assert len(result.ghosts) + len(result.duplicates) == 1


def two_people_two_views() -> tuple[CameraRig, np.ndarray, np.ndarray, list[np.ndarray]]:
    """The classic ghost set-up: two cameras, two people and their perfect detections."""
    K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])
    target = np.array([0.0, 0.0, 900.0])
    cams = [Camera.from_rotation_centre(look_at(np.array(c, float), target), np.array(c, float), K,
                                        image_size=(1280, 720), name=f"c{i}")
            for i, c in enumerate([(-4000.0, -3000.0, 2600.0), (3500.0, -3500.0, 1500.0)])]
    rig = CameraRig(tuple(cams))
    a, b = standing_person(-700, 300, 1.0, 0.2), standing_person(800, -200, 1.1, 2.5, arm=350)
    views = detections(rig, [a, b])
    return rig, a, b, views


def test_classic_ghosts_of_two_people_in_two_views_are_removed() -> None:
    """Two people, two views: the rays meet in four places, two people and two ghosts (each one
    person's joints in one view with the other person's in the other). The ghosts' rays do not
    meet joint by joint, and each 2D person explains one pose only: the two people remain."""
    rig, a, b, views = two_people_two_views()
    cam_arrays = RigArrays.from_rig(rig)

    def triangulated(first: np.ndarray, second: np.ndarray) -> np.ndarray:
        px = np.stack([first[:, :2], second[:, :2]], axis=1)
        return triangulate(cam_arrays, px, np.ones((17, 2)), 1e9).points
    g1, g2 = triangulated(views[0][0], views[1][1]), triangulated(views[0][1], views[1][0])
    assert np.isfinite(g1).all() and np.linalg.norm(g1 - a, axis=1).mean() > 300
    candidates = np.stack([g1, a + 30, g2, b - 30])
    result = refine_poses(candidates, np.array([0.95, 0.6, 0.9, 0.5]), rig, evidence(views), "coco17")
    assert_recovered(result, [a, b])
    assert sorted(result.ghosts) == [0, 2]


def test_a_ghost_with_more_evidence_than_either_person_does_not_take_their_views() -> None:
    """The ghost G is one person's rays in view 0 and another's in view 1, which meet exactly; X
    is seen by views 0 and 2, Y by views 1 and 2, each partly occluded in view 2. G's agreeing
    evidence (34 joints) is more than X's or Y's (29); by evidence alone G came first, took X's
    view 0 and Y's view 1, and both people were dropped. The network's scores (G 0.4) decide."""
    rig = load_rig("builtin:shelf")
    ghost = standing_person(0, 0, 1.0, 0.4)
    centres = [cam.centre for cam in rig]
    x = centres[0] + 1.25 * (ghost - centres[0])      # on view 0's rays through the ghost's joints
    y = centres[1] + 0.8 * (ghost - centres[1])       # on view 1's rays
    views = detections(rig, [x, y])
    assert (views[0][0, :, 2] > 0).all() and (views[1][1, :, 2] > 0).all() and (views[2][:, :, 2] > 0).all()
    np.testing.assert_allclose(views[0][0, :, :2], rig[0].project(ghost)[0], atol=1e-6)
    np.testing.assert_allclose(views[1][1, :, :2], rig[1].project(ghost)[0], atol=1e-6)
    views[0][1, :, 2] = 0.0                            # Y not in view 0, X not in view 1
    views[1][0, :, 2] = 0.0
    views[2][:, 12:, 2] = 0.0                          # both occluded below the hips in view 2
    for v in (3, 4):
        views[v][:, :, 2] = 0.0
    candidates = np.stack([ghost + 20.0, x - 20.0, y + 20.0])
    result = refine_poses(candidates, np.array([0.4, 0.95, 0.9]), rig, evidence(views), "coco17")
    assert_recovered(result, [x, y])
    assert result.ghosts == [0]


@pytest.mark.parametrize("name", ["panoptic", "pose2sim"])
def test_distorted_rigs_refine_to_below_one_millimetre(name: str, rng: np.random.Generator) -> None:
    rig = pose2sim_rig() if name == "pose2sim" else load_rig("builtin:panoptic")
    centre = (-1400, 0) if name == "pose2sim" else (0, 0)
    person = standing_person(*centre, 1.0, 0.5)
    result = refine_poses(perturbed(person, rng)[None], np.array([0.9]), rig, evidence(detections(rig, [person])),
                          "coco17")
    assert_recovered(result, [person])


def test_a_pose_beside_a_camera_takes_no_one_from_that_view(rng: np.random.Generator) -> None:
    """A Panoptic HD lens model sends points far outside its image anywhere (here four joints of a
    person near camera 00_12 land 1e4-1e9 px away): that person's size in the view was enormous,
    its association cost to every 2D person there ~0, and it took the one 2D person the other
    person had in that view. Joints beyond :data:`IMAGE_MARGIN` of the image are not in the view."""
    from fastervoxelpose.refine.association import IMAGE_MARGIN, near_images, pose_pixels
    rig = load_rig("builtin:panoptic")
    near_camera, other = standing_person(-1041, 3401, 1.0, 4.39), standing_person(0, 0, 1.0, 0.5)
    px, front, _ = pose_pixels(RigArrays.from_rig(rig), near_camera[None])
    exploded = front[0, 2] & (np.abs(px[0, 2]).max(axis=-1) > 1e4)
    assert 0 < exploded.sum() < 17  # the case: some joints in front of the camera, far off its image
    assert not near_images(px, rig.image_sizes)[0, 2][exploded].any()
    views = detections(rig, [near_camera, other])
    views = [v if i in (0, 2) else v[:1] for i, v in enumerate(views)]  # `other` in views 0 and 2 only
    seen = [[bool((v[k, :, 2] > 0).any()) if k < len(v) else False for v in views] for k in range(2)]
    assert seen == [[False, True, False, False, True], [True, False, True, False, False]]
    candidates = np.stack([perturbed(near_camera, rng, 30.0), perturbed(other, rng, 30.0)])
    result = refine_poses(candidates, np.array([0.9, 0.9]), rig, evidence(views), "coco17")
    assert_recovered(result, [near_camera, other], tol_mm=60.0)
    # near_images: a margin of the image each side; a view of unknown size bounds nothing; NaN is out
    pixels = np.array([[-0.4, 0.5], [1.4, 1.4], [-0.6, 0.5], [0.5, 1.6], [np.nan, 0.5]]) * [100, 50]
    sizes = [(100, 50), None]
    inside = near_images(np.stack([pixels, pixels])[None], sizes)
    np.testing.assert_array_equal(inside, [[[True, True, False, False, False], [True] * 4 + [False]]])
    assert IMAGE_MARGIN == 0.5
    np.testing.assert_array_equal(near_images(np.stack([pixels, pixels])[None], sizes, margin=0.0)[0, 1],
                                  [True] * 4 + [False])  # an unknown size bounds nothing at any margin
    with pytest.raises(ValueError, match="image_sizes: expected 2"):
        near_images(np.stack([pixels, pixels])[None], sizes[:1])


def test_modes_and_errors(shelf_scene, rng: np.random.Generator) -> None:
    rig, people = shelf_scene
    candidates = np.stack([perturbed(p, rng) for p in people])
    ev = evidence(detections(rig, people))
    none = refine_poses(candidates, np.ones(3), rig, ev, "coco17", mode="none")
    np.testing.assert_array_equal(none.poses, candidates)
    assert not none.refined and (none.views == 0).all()
    verify = refine_poses(candidates, np.ones(3), rig, ev, "coco17", mode="verify")
    np.testing.assert_array_equal(verify.poses, candidates[verify.index])
    assert refine_poses(candidates, np.ones(3), rig, None, "coco17").poses.shape == candidates.shape
    with pytest.raises(ValueError, match="refine: expected one of"):
        check_mode("fast")
    with pytest.raises(ValueError, match="evidence: expected 5 views"):
        refine_poses(candidates, np.ones(3), rig, KeypointEvidence(ev.pixels[:2], ev.scores[:2]), "coco17")
    with pytest.raises(ValueError, match="min_views"):
        RefineConfig(min_views=1)
    assert flip_pairs("toy").shape == (0, 3)
    assert flip_pairs("coco17")[:, 2].tolist() == [0, 0, 0, 0, 0, 1, 1, 1]


# --- the proposal gate ------------------------------------------------------------------------------
def hip_root(pose: np.ndarray) -> np.ndarray:
    return pose[[11, 12]].mean(axis=0)


def test_the_gate_keeps_people_and_drops_roots_no_two_views_see(shelf_scene, rng: np.random.Generator) -> None:
    """People's roots (network-sized errors) pass; a root 1 m from everyone fails; the classic
    ghost (one person's ray in one view, another's in the other: both views see a root there)
    passes the gate and is left to the verification; a view without the hips still supports
    through the person's box; and the gated proposals are ghosts of the refinement."""
    rig, people = shelf_scene
    cams = RigArrays.from_rig(rig)
    ev = evidence(detections(rig, people))
    roots = np.stack([hip_root(p) + rng.normal(0, 40, 3) for p in people] + [[1800.0, -1500.0, 950.0]])
    support = root_support(cams, roots, ev, (11, 12), 300.0)
    assert support[:3].sum(axis=1).min() >= 2 and support[3].sum() == 0
    np.testing.assert_array_equal(gate_proposals(cams, roots, ev, (11, 12), 300.0, 2), [True, True, True, False])
    assert not gate_proposals(cams, roots, ev, (11, 12), 5.0, 2)[:3].all(), "a 5 mm gate is tighter than the errors"

    no_hips = KeypointEvidence(ev.pixels.copy(), ev.scores.copy())
    no_hips.pixels[:, :, [11, 12]] = np.nan
    assert gate_proposals(cams, roots, no_hips, (11, 12), 300.0, 2).tolist() == [True, True, True, False]

    candidates = np.stack([perturbed(p, rng) for p in people] + [perturbed(people[0], rng) + [1800, -1300, 0]])
    gated = Refiner(rig, "coco17", root_joints=(11, 12))(candidates, np.ones(4), ev, roots=roots)
    plain = Refiner(rig, "coco17")(candidates[:3], np.ones(3), ev)
    assert 3 in gated.ghosts and sorted(gated.index.tolist()) == sorted(plain.index.tolist())
    np.testing.assert_allclose(gated.poses, plain.poses, atol=1e-9)
    with pytest.raises(ValueError, match=r"roots: expected \(4, 3\)"):
        Refiner(rig, "coco17", root_joints=(11, 12))(candidates, np.ones(4), ev, roots=roots[:2])
    with pytest.raises(ValueError, match="root_joints"):
        root_support(cams, roots, ev, (40,), 300.0)
    with pytest.raises(ValueError, match="gate_mm"):
        RefineConfig(gate_mm=-1.0)
    assert Refiner(rig, "coco17", RefineConfig(gate_mm=0.0), (11, 12)).proposal_gate(ev) is None
    assert Refiner(rig, "coco17").proposal_gate(ev) is None, "no root joints, no gate"

    # heatmaps: the same decisions from rendered Gaussians
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    pixels = [np.stack([cam.project(p)[0] for p in people]) for cam in rig]
    hm = HeatmapEvidence(render_heatmaps(pixels, [geometry] * len(rig), sigma=2.0, subpixel=True), geometry)
    np.testing.assert_array_equal(gate_proposals(cams, roots, hm, (11, 12), 300.0, 2), [True, True, True, False])


def test_the_heatmap_gate_sees_a_person_without_hips_by_the_shoulders_and_knees(shelf_scene,
                                                                                rng: np.random.Generator) -> None:
    """Heatmaps whose hips only one view shows (noise or an occluder took them from the others,
    and heatmaps have no person's box to fall back on): the hips alone pass no proposal; with the
    skeleton's shoulders and knees where a person standing on the root has them, the people pass
    and a root 1 m from everyone still fails; so does a person's root lifted 1.2 m (its shoulders'
    and knees' places are then empty); the Refiner's gate uses them."""
    rig, people = shelf_scene
    cams = RigArrays.from_rig(rig)
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    pixels = [np.stack([cam.project(p)[0] for p in people]) for cam in rig]
    heatmaps = render_heatmaps(pixels, [geometry] * len(rig), sigma=2.0, subpixel=True)
    heatmaps[1:, ..., [11, 12]] = 0.0                                        # hips in view 0 only
    hm = HeatmapEvidence(heatmaps, geometry)
    roots = np.stack([hip_root(p) + rng.normal(0, 40, 3) for p in people]
                     + [[1800.0, -1500.0, 950.0], hip_root(people[0]) + [0.0, 0.0, 1200.0]])
    torso = torso_joints("coco17")
    assert [COCO.joints[j] for j, _ in torso] == ["l_shoulder", "r_shoulder", "l_knee", "r_knee"]
    assert torso_joints("toy4") == (), "a skeleton without known joint names: the hips alone"
    assert not gate_proposals(cams, roots, hm, (11, 12), 300.0, 2).any()
    assert gate_proposals(cams, roots, hm, (11, 12), 300.0, 2, torso=torso).tolist() == [True] * 3 + [False] * 2
    assert Refiner(rig, "coco17", root_joints=(11, 12)).proposal_gate(hm)(roots).tolist() == [True] * 3 + [False] * 2
    with pytest.raises(ValueError, match="torso: expected joint indices"):
        root_support(cams, roots, hm, (11, 12), 300.0, torso=((17, 500.0),))


def test_the_classic_ghost_passes_the_gate_for_the_verification_to_remove() -> None:
    rig, a, b, views = two_people_two_views()
    arrays = RigArrays.from_rig(rig)
    px = np.stack([views[0][0][[11, 12], :2].mean(0), views[1][1][[11, 12], :2].mean(0)])[None]
    ghost_root = triangulate(arrays, px, np.ones((1, 2)), 1e9).points
    roots = np.concatenate([ghost_root, [hip_root(a), hip_root(b)]])
    assert gate_proposals(arrays, roots, evidence(views), (11, 12), 300.0, 2).all()


def test_the_gate_asks_only_the_views_whose_images_hold_the_root(shelf_scene, rng: np.random.Generator) -> None:
    """A person whose root one view images (the others' images, made small here, do not hold it)
    and that view shows, passes with ``image_sizes`` and fails without; a root that three images
    hold and none shows fails, and so does one that no image holds (one supporting view is the
    least); the Refiner passes its rig's image sizes."""
    rig, people = shelf_scene
    cams = RigArrays.from_rig(rig)
    person = people[0]
    views = detections(rig, [person])
    for v in range(1, len(rig)):
        views[v] = np.zeros((0, 17, 3))                      # only view 0 shows the person
    ev = evidence(views)
    far = [1800.0, -1500.0, 950.0]
    roots = np.stack([hip_root(person) + rng.normal(0, 40, 3), far])
    full = rig.image_sizes
    small = [full[0]] + [(8, 8)] * (len(rig) - 1)           # views 1-4 image neither root, view 0 the person's
    assert views_imaging(cams, roots, full).sum(axis=1).tolist() == [5, 3]
    assert views_imaging(cams, roots, small).sum(axis=1).tolist() == [1, 0]
    assert views_imaging(cams, roots, [None] * len(rig)).all(), "a view of unknown size: in front is enough"
    assert gate_proposals(cams, roots, ev, (11, 12), 300.0, 2).tolist() == [False, False]
    assert gate_proposals(cams, roots, ev, (11, 12), 300.0, 2, image_sizes=full).tolist() == [False, False]
    assert gate_proposals(cams, roots, ev, (11, 12), 300.0, 2, image_sizes=small).tolist() == [True, False]
    with pytest.raises(ValueError, match="image_sizes: expected one"):
        gate_proposals(cams, roots, ev, (11, 12), 300.0, 2, image_sizes=full[:2])
    small_rig = CameraRig([dataclasses.replace(c, image_size=wh) for c, wh in zip(rig, small)])
    assert Refiner(small_rig, "coco17", root_joints=(11, 12)).proposal_gate(ev)(roots).tolist() == [True, False]


# --- heatmaps --------------------------------------------------------------------------------------
def test_heatmap_peaks_refine_rendered_people(shelf_scene, rng: np.random.Generator) -> None:
    """Heatmaps of the three people, Gaussians centred on the exact projections: the sub-pixel
    peaks give every joint back (< 1 mm); rendered the reference's way (on floor(coordinate)),
    the half-pixel offset keeps them within the heatmap's resolution."""
    rig, people = shelf_scene
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    pixels = [np.stack([cam.project(p)[0] for p in people]) for cam in rig]
    candidates = np.stack([perturbed(p, rng, 40.0) for p in people])
    def joint_errors(result) -> np.ndarray:
        assert_recovered(result, people, tol_mm=40.0)
        return np.concatenate([np.linalg.norm(result.poses[i] - people[int(np.argmin(
            [np.abs(result.poses[i] - p).max() for p in people]))], axis=1) for i in range(len(result))])
    exact = render_heatmaps(pixels, [geometry] * len(rig), sigma=2.0, subpixel=True)
    errors = joint_errors(Refiner(rig, "coco17")(candidates, np.ones(3), HeatmapEvidence(exact, geometry)))
    # exact but for where two people's Gaussians overlap in a view (the max of the two shifts a peak)
    assert np.mean(errors < 1.0) > 0.9 and errors.max() < 5.0
    floor = render_heatmaps(pixels, [geometry] * len(rig), sigma=2.0)
    errors = joint_errors(Refiner(rig, "coco17")(candidates, np.ones(3), HeatmapEvidence(floor, geometry, 0.5)))
    assert np.median(errors) < 10.0
    biased = joint_errors(Refiner(rig, "coco17")(candidates, np.ones(3), HeatmapEvidence(floor, geometry, 0.0)))
    assert np.median(biased) > np.median(errors), "the half-pixel offset of floor-rendered heatmaps matters"


def test_a_joint_one_view_sees_moves_onto_that_views_ray(shelf_scene, rng: np.random.Generator) -> None:
    """A wrist that only view 2 sees cannot be triangulated: the network's wrist, moved by the
    pose's mean error on its triangulated joints, goes to the closest point of view 2's ray (it
    reprojects onto the observed pixel there); with ``single_view_rays=False`` it stays the
    network's (as it did before)."""
    rig, people = shelf_scene
    truth = people[0]
    views = detections(rig, [truth])
    wrist = COCO.index("l_wrist")
    for v in (0, 1, 3, 4):
        views[v][0, wrist, 2] = 0.0
    candidate = perturbed(truth, rng, 60.0)[None]
    result = refine_poses(candidate, np.array([0.9]), rig, evidence(views), "coco17")
    assert result.views[0, wrist] == 1 and result.residual_px[0, wrist] == 0.0
    px, _ = rig[2].project(result.poses[0, wrist][None])
    np.testing.assert_allclose(px[0], views[2][0, wrist, :2], atol=1e-3)
    others = np.arange(17) != wrist                                   # triangulated exactly: the truth
    prior = candidate[0, wrist] + (truth[others] - candidate[0, others]).mean(axis=0)
    ray = (truth[wrist] - rig[2].centre) / np.linalg.norm(truth[wrist] - rig[2].centre)
    expected = truth[wrist] + ((prior - truth[wrist]) @ ray) * ray
    np.testing.assert_allclose(result.poses[0, wrist], expected, atol=0.5)
    kept = refine_poses(candidate, np.array([0.9]), rig, evidence(views), "coco17",
                        config=RefineConfig(single_view_rays=False))
    assert kept.views[0, wrist] == 0
    np.testing.assert_array_equal(kept.poses[0, wrist], candidate[0, wrist])


# --- the paths poses leave the model by --------------------------------------------------------------
def test_pipeline_and_run_inference_refine_alike() -> None:
    """The shipped universal model on the packaged Pose2Sim frames: ``Pipeline`` and
    ``run_inference`` give the same verified, refined people (confidence included), and the
    participant is re-triangulated from the views."""
    from fastervoxelpose.io.sources import openpose_frames
    from fastervoxelpose.runtime.inference import run_inference
    from fastervoxelpose.runtime.loading import adapt_model, load_model, rig_geometry
    from fastervoxelpose.runtime.pipeline import Pipeline
    from fastervoxelpose.core.space import Space
    from fastervoxelpose.runtime.zoo import available_models

    if "universal" not in available_models():
        pytest.skip("the shipped 'universal' model is not installed")
    rig = pose2sim_rig()
    model, _ = load_model("universal")
    geometry = rig_geometry(model, rig)
    model.adapt(Space((6000.0, 6000.0, 2000.0), (-900.0, 0.0, 800.0), model.config.space.voxels), geometry, regrid=True)
    adapt_model(model, geometry)
    _, frames = openpose_frames(PACKAGE_DATA / "demo" / "pose2sim" / "pose", rig, model, "body25b",
                                geometry=geometry, limit=2)
    frames = list(frames)
    results = []
    run_inference(model, rig, frames, lambda r, _: results.append(r), track=False)
    with Pipeline(model, rig, track=False) as pipe:
        piped = list(pipe.run(frames))
    for a, b in zip(results, piped, strict=True):
        assert 1 <= len(a.people) == len(b.people) <= 2
        for p, q in zip(a.people, b.people):
            np.testing.assert_allclose(p.joints, q.joints, atol=1e-6)
            np.testing.assert_array_equal(p.confidence, q.confidence)
        participant = a.people[0]
        assert participant.confidence is not None and (participant.confidence[:, 0] >= 2).sum() >= 14


def test_bench_refine_prints_its_table(capsys) -> None:
    from fastervoxelpose.cli import main

    assert main(["bench", "refine", "--people", "1", "2", "--repeats", "1"]) == 0
    text = capsys.readouterr().out
    assert "per-point ms" in text and "<= 1.0 ms/person" in text
    assert len([line for line in text.splitlines() if line.strip()[:1].isdigit()]) == 2
    assert main(["bench", "refine", "--people", "1", "--repeats", "1", "--reference"]) == 0
    text = capsys.readouterr().out
    assert "numpy ms/p" in text and len([line for line in text.splitlines() if line.strip()[:1].isdigit()]) == 1


def test_shipped_models_carry_the_min_score_chosen_on_validation_scenes() -> None:
    """Each shipped model's default ``min_score`` is the one scripts/choose_min_score.py chose on
    validation scenes (seed 1000003, not the test seed) for precision@500 >= 95 % after
    refinement, stored in its metadata with the curves it was chosen on."""
    from fastervoxelpose.runtime.zoo import available_models, model_info

    checked = 0
    for name in available_models():
        choice = model_info(name)["extra"].get("min_score_choice")
        if choice is None:
            continue
        checked += 1
        assert model_info(name)["config"]["min_score"] == choice["min_score"]
        assert choice["seed"] == 1_000_003 and choice["refine"] == "full"
        for rig, curve in choice["curves"].items():
            assert curve[str(choice["min_score"])]["precision@500"] >= choice["target_precision@500"], (name, rig)
    if not checked:
        pytest.skip("no shipped model with a recorded min_score choice is installed")


def test_mean_joint_distances_match_a_loop_over_the_poses(rng: np.random.Generator) -> None:
    from fastervoxelpose.refine.verification import mean_joint_distances

    pose, others = rng.normal(0, 500, (17, 3)), rng.normal(0, 500, (6, 17, 3))
    pose[[2, 5]] = np.nan
    others[1, 3] = np.nan
    others[4] = np.nan                                     # no joint in common: inf
    expected = []
    for other in others:
        d = [np.linalg.norm(p - q) for p, q in zip(pose, other) if np.isfinite(p).all() and np.isfinite(q).all()]
        expected.append(np.mean(d) if d else np.inf)
    np.testing.assert_allclose(mean_joint_distances(pose, others), expected, rtol=1e-12)
