"""Synthetic scenes: seeded and reproducible, the placement rules, and the heatmap synthesis."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose.core.skeletons import pose_root
from fastervoxelpose import Camera, CameraRig, HeatmapGeometry, Space
from fastervoxelpose.datasets import heatmaps_from_poses
from fastervoxelpose.datasets.mocap import PosePrior, load_cmu_poses
from fastervoxelpose.datasets.synthetic import (DetectorErrors, HeatmapAugmentation, HeatmapSynthesizer, PlacementRules,
                                       PosePool, SceneGenerator, SyntheticStream, box_iou)

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
SPACE = Space((8000.0, 8000.0, 2000.0), (450.0, -320.0, 800.0), (80, 80, 20))


def ring_rig(n: int = 5, size: tuple[int, int] = (1032, 776)) -> CameraRig:
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        centre = np.array([450 + 5000 * np.cos(a), -320 + 5000 * np.sin(a), 2500.0])
        f = np.array([450.0, -320.0, 600.0]) - centre; f /= np.linalg.norm(f)
        r = np.cross(f, [0, 0, 1.0]); r /= np.linalg.norm(r)
        R = np.stack([r, np.cross(f, r), f])
        cams.append(Camera.from_rotation_centre(R, centre, np.array([[700.0, 0, 516], [0, 700.0, 388], [0, 0, 1]]),
                                                image_size=size, name=f"c{i}"))
    return CameraRig(tuple(cams))


@pytest.fixture(scope="module")
def prior() -> PosePrior:
    mocap = DATA / "mocap_cmu" / "fairmotion_tests"
    if mocap.exists():
        return PosePrior(np.concatenate(list(load_cmu_poses(mocap, stride=16).values())))
    pytest.skip("mocap data not available")


def standing_pool() -> PosePool:
    """A synthetic upright COCO-17 person (no data needed)."""
    z = np.array([1600, 1650, 1650, 1620, 1620, 1450, 1450, 1150, 1150, 900, 900, 950, 950, 500, 500, 80, 80.0])
    x = np.array([0, -30, 30, -80, 80, -180, 180, -220, 220, -230, 230, -100, 100, -110, 110, -110, 110.0])
    pose = np.stack([x, np.zeros(17), z], axis=1)
    return PosePool(pose[None])


def test_same_seed_same_scene_any_order_and_streaming(prior: PosePrior) -> None:
    rig = ring_rig()
    a = SceneGenerator(prior, rig, SPACE, seed=3)
    b = SceneGenerator(prior, rig, SPACE, seed=3)
    np.testing.assert_array_equal(a.scene(5).poses_mm, b.scene(5).poses_mm)
    later = [s.poses_mm for s in b.stream(3, 3)]
    np.testing.assert_array_equal(later[2], a.scene(5).poses_mm)       # order-independent
    assert not np.array_equal(a.scene(5).poses_mm, a.scene(6).poses_mm)
    c = SceneGenerator(prior, rig, SPACE, seed=4)
    assert not np.array_equal(a.scene(5).poses_mm, c.scene(5).poses_mm)
    assert inspect.isgenerator(a.stream())                                 # never a list of scenes


def test_placement_rules_hold(prior: PosePrior) -> None:
    rig = ring_rig()
    rules = PlacementRules(max_people=10)
    gen = SceneGenerator(prior, rig, SPACE, rules=rules, seed=0)
    counts = []
    (x0, y0, _), (x1, y1, _) = SPACE.bounds_mm
    for scene in gen.stream(0, 40):
        p = scene.poses_mm
        counts.append(len(p))
        assert 1 <= len(p) <= 10
        boxes = np.concatenate([p[..., :2].min(1), p[..., :2].max(1)], axis=1)
        assert np.all(boxes[:, 0] >= x0) and np.all(boxes[:, 2] <= x1)
        assert np.all(boxes[:, 1] >= y0) and np.all(boxes[:, 3] <= y1)
        for i in range(len(p)):
            for j in range(i):
                assert box_iou(boxes[i], boxes[j]) < 0.01
        roots = pose_root(p, "coco17").copy()
        roots[:, 2] = 1000.0
        assert np.all(gen.views_seeing(roots) >= 2)                        # >= 2 cameras see each person
        assert p[..., 2].min() > -1e-6                                     # on the floor, z up
    assert len(set(counts)) > 4 and max(counts) >= 8


def test_rotation_is_about_the_vertical_and_keeps_the_body() -> None:
    pool = standing_pool()
    gen = SceneGenerator(pool, ring_rig(), SPACE, rules=PlacementRules(max_people=3), seed=1)
    base = pool.poses[0]
    yaws = []
    for scene in gen.stream(0, 20):
        for person in scene.poses_mm:
            np.testing.assert_allclose(person[:, 2], base[:, 2])           # heights unchanged
            np.testing.assert_allclose(np.linalg.norm(person[5] - person[15]), np.linalg.norm(base[5] - base[15]))
            d = person[6] - person[5]
            yaws.append(np.arctan2(d[1], d[0]))
    assert np.ptp(yaws) > 5.0                                              # rotations spread over the circle


def test_two_view_rule_rejects_unseen_places() -> None:
    # one camera only: nobody can be seen by 2 views, so every scene is empty
    gen = SceneGenerator(standing_pool(), CameraRig((ring_rig()[0],)), SPACE, rules=PlacementRules(max_trials=20))
    assert gen.scene(0).num_people == 0 and gen.scene(0).trials == 20


def test_clean_heatmaps_match_projected_ground_truth() -> None:
    rig = ring_rig()
    geo = [HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))] * len(rig)
    scene = SceneGenerator(standing_pool(), rig, SPACE, seed=2).scene(0)
    clean = HeatmapSynthesizer(rig, geo, augment=None, errors=None).render(scene)
    np.testing.assert_array_equal(clean, heatmaps_from_poses(scene.poses_mm, rig, geo))
    assert clean.shape == (5, 152, 200, 17) and clean.dtype == np.float32


def test_augmentation_and_detector_errors(prior: PosePrior) -> None:
    rig = ring_rig()
    geo = [HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))] * len(rig)
    gen = SceneGenerator(prior, rig, SPACE, seed=5)
    scenes = [s for s in gen.stream(0, 12) if s.num_people >= 2]
    clean = HeatmapSynthesizer(rig, geo, augment=None, errors=None)
    # amplitude augmentation: peaks drop below 1 for some joints, never above 1
    amp = HeatmapSynthesizer(rig, geo, augment=HeatmapAugmentation(occlusion_probability=0.0), errors=None)
    single = SceneGenerator(standing_pool(), rig, SPACE, rules=PlacementRules(max_people=1), seed=5)
    peaks = np.concatenate([amp.render(s).max(axis=(1, 2)).ravel() for s in single.stream(0, 10)])
    assert peaks.max() <= 1.0 and np.mean((peaks > 0) & (peaks < 0.8)) > 0.02
    # occlusion really occludes: a fully occluding setting removes most evidence
    occ = HeatmapSynthesizer(rig, geo, augment=HeatmapAugmentation(amplitude_probability=0.0, other=(1, 0),
                                                                  elbow=(1, 0), wrist=(1, 0), occlusion_probability=1.0,
                                                                  occlusion_size=(0.5, 0.5)), errors=None)
    s = scenes[0]
    assert occ.render(s).sum() < 0.9 * clean.render(s).sum()
    # missed people: with miss probability 1 nothing is drawn
    miss = HeatmapSynthesizer(rig, geo, augment=None, errors=DetectorErrors(miss_probability=1.0, false_positive_rate=0))
    assert miss.render(s).max() == 0
    # false positives: drawn in single views only, even for an empty scene
    fp = HeatmapSynthesizer(rig, geo, augment=None, errors=DetectorErrors(miss_probability=1.0, false_positive_rate=3.0),
                            false_positive_poses=prior)
    assert fp.render(s).max() > 0.9
    # swaps: left/right labels exchanged -> heatmaps of a person's left and right channels trade places
    swap = HeatmapSynthesizer(rig, geo, augment=None, errors=DetectorErrors(jitter=0, outlier_probability=0,
                                                                           miss_probability=0, false_positive_rate=0,
                                                                           swap_probability=1.0))
    flip = list(range(17)); flip[1], flip[2], flip[3], flip[4] = 2, 1, 4, 3
    for a_, b_ in ((5, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16)):
        flip[a_], flip[b_] = b_, a_
    np.testing.assert_array_equal(swap.render(s), clean.render(s)[..., flip])
    # jitter moves peaks but keeps them near the truth
    jit = HeatmapSynthesizer(rig, geo, augment=None, errors=DetectorErrors(jitter=0.02, outlier_probability=0,
                                                                          miss_probability=0, false_positive_rate=0,
                                                                          swap_probability=0))
    a, b = jit.render(s), clean.render(s)
    assert not np.array_equal(a, b) and abs(a.sum() - b.sum()) < 0.2 * b.sum()
    # reproducible per scene
    full = HeatmapSynthesizer(rig, geo, false_positive_poses=prior)
    np.testing.assert_array_equal(full.render(s), full.render(s))


def test_keypoints_are_the_people_the_heatmaps_were_drawn_from(prior: PosePrior) -> None:
    rig = ring_rig()
    geo = [HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))] * len(rig)
    scenes = [s for s in SceneGenerator(prior, rig, SPACE, seed=5).stream(0, 12) if s.num_people >= 2][:3]
    occluding = HeatmapAugmentation(occlusion_probability=1.0, occlusion_size=(0.5, 0.5))
    full = HeatmapSynthesizer(rig, geo, augment=occluding, false_positive_poses=prior)
    clean = HeatmapSynthesizer(rig, geo, augment=None, errors=None)
    drawn = {"full": 0, "clean": 0}
    for s in scenes:
        for name, synth in (("full", full), ("clean", clean)):
            heatmaps, people = synth.render_with_keypoints(s)
            np.testing.assert_array_equal(heatmaps, synth.render(s))  # the same draws
            assert len(people) == len(rig)
            for v, (pixels, scores) in enumerate(people):
                seen = np.isfinite(pixels).all(axis=-1)
                np.testing.assert_array_equal(seen, scores > 0)
                drawn[name] += int(seen.sum())
                # every reported joint is drawn where it is, and not occluded
                hm = geo[v].image_to_heatmap_points(pixels[seen])
                p, j = np.nonzero(seen)
                x, y = np.floor(hm).astype(int).T
                assert (heatmaps[v, y, x, j] > 0).all()
    assert 0 < drawn["full"] < drawn["clean"]  # misses and occlusions drop joints


def test_training_stream_shards_and_pads() -> None:
    rig = ring_rig()
    geo = [HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))] * len(rig)
    gen = SceneGenerator(standing_pool(), rig, SPACE, rules=PlacementRules(max_people=4), seed=9)
    stream = SyntheticStream(gen, HeatmapSynthesizer(rig, geo), count=6)
    items = list(stream)
    assert [it["index"] for it in items] == list(range(6))
    shards = [it["index"] for w in range(2) for it in stream.iterate(w, 2)]
    assert sorted(shards) == list(range(6))
    it = items[0]
    assert it["heatmaps"].shape == (5, 152, 200, 17) and it["poses_mm"].shape == (4, 17, 3)
    n = it["num_people"]
    assert np.isfinite(it["poses_mm"][:n]).all() and np.isnan(it["poses_mm"][n:]).all()
    np.testing.assert_array_equal(it["heatmaps"], next(iter(stream))["heatmaps"])   # reproducible
