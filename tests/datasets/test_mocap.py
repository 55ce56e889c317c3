"""Motion capture: BVH and ASF/AMC readers, FK, the landmark mapping and the augmented prior."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose.datasets.mocap import (LANDMARKS, PosePrior, canonicalise, landmarks_from_motion, landmarks_to_skeleton,
                                   load_cmu_poses, read_amc, read_asf, read_bvh, within_limits)
from fastervoxelpose.datasets.mocap.landmarks import PARENTS, L
from fastervoxelpose.datasets.mocap.prior import bend, crouch, mirror, perturb_angles, reach, scale_body

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
MOCAP = DATA / "mocap_cmu"
FAIR = MOCAP / "fairmotion_tests"
HOLDOUT = "131_03"   # start-hop-stop: kept out of the training prior


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not available: {path}")
    return path


@pytest.fixture(scope="module")
def trials() -> dict[str, np.ndarray]:
    return load_cmu_poses(need(MOCAP), stride=8, exclude=(HOLDOUT,))


def bone_lengths(p: np.ndarray) -> np.ndarray:
    return np.stack([np.linalg.norm(p[..., j, :] - p[..., PARENTS[j], :], axis=-1) for j in range(1, len(LANDMARKS))], -1)


def test_bvh_reader_and_fk_keep_bone_lengths() -> None:
    m = read_bvh(need(FAIR / "01_01.bvh"))
    assert m.num_frames == 2752 and m.frame_time == pytest.approx(1 / 120, rel=1e-3)
    assert sum(not n.endswith("_end") for n in m.names) == 31
    P, G = m.forward_kinematics(slice(0, 200))
    np.testing.assert_allclose(G @ np.swapaxes(G, -1, -2), np.broadcast_to(np.eye(3), G.shape), atol=1e-9)
    femur = np.linalg.norm(P[:, m.index("LeftLeg")] - P[:, m.index("LeftUpLeg")], axis=-1)
    assert np.ptp(femur) < 1e-9 and 350 < femur[0] < 450   # CMU unit = 1/0.45 inch -> a 40 cm femur


def test_asf_amc_matches_the_bvh_conversion_of_the_same_trial() -> None:
    asf = read_asf(need(FAIR / "01.asf"))
    assert asf.length_unit == 0.45 and asf.bones["ltibia"].dofs == ["rx"] and asf.bones["ltibia"].limits == [(-10.0, 170.0)]
    amc = read_amc(FAIR / "01_01.amc", asf)
    bvh = read_bvh(FAIR / "01_01.bvh")
    assert amc.num_frames == 2751
    frames = np.arange(0, 2751, 25)
    a = landmarks_from_motion(amc, frames)
    b = landmarks_from_motion(bvh, frames + 1)          # the BVH has one extra (rest) frame first
    legs = [L[n] for n in ("pelvis", "l_hip", "l_knee", "l_ankle", "l_toe", "r_hip", "r_knee", "r_ankle", "r_toe")]
    np.testing.assert_allclose(a[:, legs], b[:, legs], atol=0.01)  # the files round to 1e-4 units
    assert np.linalg.norm(a - b, axis=-1).max() < 10.0     # upper body: thorax restored (5 mm)
    raw = landmarks_from_motion(bvh, frames + 1, fix_thorax=False)
    assert np.linalg.norm(a - raw, axis=-1)[:, L["neck"]].mean() > 100.0   # the gap it fixes


def test_canonical_landmarks_z_up_feet_on_floor(trials: dict[str, np.ndarray]) -> None:
    assert set(trials) == {"bvh11_resources/131_01.bvh", "bvh11_resources/131_02.bvh",
                           "fairmotion_tests/01_01.bvh", "fairmotion_tests/01_01.amc", "fairmotion_tests/11_01.amc"}
    for name, p in trials.items():
        np.testing.assert_allclose(p[:, L["pelvis"], :2], 0.0, atol=1e-9)
        feet = np.minimum(p[:, [L["l_ankle"], L["r_ankle"]], 2].min(1) - 80, p[:, [L["l_toe"], L["r_toe"]], 2].min(1) - 20)
        np.testing.assert_allclose(feet, 0.0, atol=1e-9)
        assert 1350 < np.median(p[:, L["head_top"], 2]) < 1700, name
        assert 800 < np.median(p[:, L["pelvis"], 2]) < 1100, name
        assert within_limits(p).mean() > 0.95, name


def test_skeleton_outputs_and_face_estimate_are_panoptic_like(trials: dict[str, np.ndarray]) -> None:
    p = trials["fairmotion_tests/01_01.amc"]
    pan = landmarks_to_skeleton(p, "panoptic15")
    coco = landmarks_to_skeleton(p, "coco17")
    assert pan.shape == (len(p), 15, 3) and coco.shape == (len(p), 17, 3)
    np.testing.assert_allclose(pan[:, 2], (coco[:, 11] + coco[:, 12]) / 2)
    assert np.all(pan[:, 0, 2] > coco[:, [5, 6], 2].mean(1))          # the neck sits above the shoulders
    ear_mid = (coco[:, 3] + coco[:, 4]) / 2
    assert 90 < np.median(np.linalg.norm(coco[:, 0] - ear_mid, axis=1)) < 130   # Panoptic: 108-124 mm
    assert 130 < np.median(np.linalg.norm(coco[:, 3] - coco[:, 4], axis=1)) < 170  # 146-161
    assert 55 < np.median(np.linalg.norm(coco[:, 1] - coco[:, 2], axis=1)) < 75    # 62-65
    # left is left: facing direction from the hips and the nose agree
    left = coco[:, 11] - coco[:, 12]
    facing = np.cross(left, [0, 0, 1.0])
    assert np.mean(np.sum((coco[:, 0] - ear_mid) * facing, -1) > 0) > 0.95


def test_augmentations_preserve_plausibility(trials: dict[str, np.ndarray]) -> None:
    rng = np.random.default_rng(0)
    p = np.concatenate(list(trials.values()))[::3]
    p = p[within_limits(p)]
    q = perturb_angles(p, rng)
    assert within_limits(q).all()
    np.testing.assert_allclose(bone_lengths(q), bone_lengths(p), atol=1e-6)   # rotations only
    assert np.abs(q - p).max() > 50
    for fn in (bend, reach):
        r = fn(p, rng)
        np.testing.assert_allclose(bone_lengths(r), bone_lengths(p), atol=1e-6)
    b = bend(p, rng, (60.0, 60.0))
    assert np.median(b[:, L["neck"], 2]) < np.median(p[:, L["neck"], 2]) - 150
    c = crouch(p, rng, (0.3, 0.3))
    thigh = lambda x: np.linalg.norm(x[:, L["l_knee"]] - x[:, L["l_hip"]], axis=-1)  # noqa: E731
    np.testing.assert_allclose(thigh(c), thigh(p), atol=1e-6)
    assert np.median(p[:, L["pelvis"], 2] - c[:, L["pelvis"], 2]) > 150
    assert within_limits(c).mean() > 0.9
    r = reach(p, rng)
    wrists = r[:, [L["l_wrist"], L["r_wrist"]], 2].max(1)
    assert np.mean(wrists > r[:, L["neck"], 2]) > 0.3                       # arms up, often
    m = mirror(p)
    np.testing.assert_allclose(m[:, L["l_knee"], 0], -p[:, L["r_knee"], 0])
    s = scale_body(p, rng)
    ratio = s[:, L["head_top"], 2] / p[:, L["head_top"], 2]
    assert 0.8 < ratio.min() and ratio.max() < 1.22


def test_prior_is_seeded_diverse_and_holds_out_a_trial(trials: dict[str, np.ndarray]) -> None:
    prior = PosePrior(np.concatenate(list(trials.values())))
    a = prior.sample(np.random.default_rng(7), 300, "panoptic15")
    b = prior.sample(np.random.default_rng(7), 300, "panoptic15")
    np.testing.assert_array_equal(a, b)
    assert a.shape == (300, 15, 3) and a[..., 2].min() > -1e-6
    raw = PosePrior(prior.landmarks, augment=False).sample(np.random.default_rng(7), 300, "panoptic15")
    trunk = lambda x: np.degrees(np.arccos(np.clip(  # noqa: E731
        (x[:, 0, 2] - x[:, 2, 2]) / np.linalg.norm(x[:, 0] - x[:, 2], axis=-1), -1, 1)))
    assert np.percentile(trunk(a), 95) > np.percentile(trunk(raw), 95) + 15   # bending poses appear
    assert np.percentile(a[:, 2, 2], 5) < np.percentile(raw[:, 2, 2], 5) - 80  # crouching poses appear
    held = load_cmu_poses(MOCAP / "bvh11_resources", stride=16)
    assert "bvh11_resources/131_03.bvh" in held and not any(HOLDOUT in k for k in trials)


def test_augmented_pool_is_seeded(trials: dict[str, np.ndarray]) -> None:
    prior = PosePrior(np.concatenate(list(trials.values())))
    a = prior.augmented_pool(500, seed=2, skeleton="coco17", chunk=128)
    np.testing.assert_array_equal(a, prior.augmented_pool(500, seed=2, skeleton="coco17", chunk=128))
    assert a.shape == (500, 17, 3) and a[..., 2].min() > -1e-6
