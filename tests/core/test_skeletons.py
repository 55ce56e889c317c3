"""Skeletons: joint sets, limbs, flips and conversions (COCO-17 -> Shelf-14 with the head fix)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose.core.skeletons import (SKELETONS, coco17_to_shelf14, conversion_matrix, convert, get_skeleton)

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def test_named_sets_sizes_and_limbs() -> None:
    sizes = {"panoptic15": 15, "panoptic19": 19, "coco17": 17, "shelf14": 14, "body25": 25, "body25b": 25}
    for name, n in sizes.items():
        s = get_skeleton(name)
        assert s.num_joints == n and len(set(s.joints)) == n
        # limbs connect the whole skeleton (one component)
        seen, stack = {0}, [0]
        while stack:
            j = stack.pop()
            for a, b in s.limbs:
                for x, y in ((a, b), (b, a)):
                    if x == j and y not in seen:
                        seen.add(y); stack.append(y)
        assert seen == set(range(n)), name
    assert get_skeleton("panoptic15").limbs[0] == (0, 1) and len(get_skeleton("panoptic15").limbs) == 14
    assert len(get_skeleton("coco17").limbs) == 19 and len(get_skeleton("shelf14").limbs) == 14
    with pytest.raises(ValueError, match="skeleton: expected one of"):
        get_skeleton("h36m")


def test_flip_swaps_left_and_right() -> None:
    coco = SKELETONS["coco17"]
    assert coco.flip[:5] == (0, 2, 1, 4, 3)
    for s in SKELETONS.values():
        for i, j in enumerate(s.flip):
            a, b = s.joints[i], s.joints[j]
            assert a == b or {a[:2], b[:2]} == {"l_", "r_"} and a[2:] == b[2:]
    assert SKELETONS["shelf14"].flip[:6] == (5, 4, 3, 2, 1, 0)


def test_body25b_and_body25_to_coco17() -> None:
    rng = np.random.default_rng(0)
    b25b = rng.normal(size=(3, 25, 2))
    coco, s = convert(b25b, "body25b", "coco17")
    np.testing.assert_array_equal(coco, b25b[:, :17])  # BODY_25B starts with the COCO-17 order
    b25 = rng.normal(size=(25, 2))
    coco, s = convert(b25, "body25", "coco17")
    np.testing.assert_array_equal(coco[5], b25[5])      # l_shoulder
    np.testing.assert_array_equal(coco[6], b25[2])      # r_shoulder
    np.testing.assert_array_equal(coco[1], b25[16])     # l_eye
    assert np.all(s == 1)


def test_coco_to_panoptic15_neck_and_hip_midpoints_and_missing() -> None:
    coco = np.random.default_rng(1).normal(size=(17, 3))
    scores = np.ones(17); scores[11] = 0.0  # left hip missing
    pan, s = convert(coco, "coco17", "panoptic15", scores)
    np.testing.assert_allclose(pan[0], (coco[5] + coco[6]) / 2)
    assert np.isnan(pan[2]).all() and s[2] == 0 and s[6] == 0      # mid-hip and l_hip need the left hip
    np.testing.assert_array_equal(pan[12], coco[12])
    W = conversion_matrix("shelf14", "coco17")
    assert not W[1:5].any()  # shelf14 has no eyes/ears
    out, s = convert(np.zeros((14, 3)), "shelf14", "coco17")
    assert np.isnan(out[1]).all() and s[1] == 0 and s[5] == 1


def test_coco17_to_shelf14_head_correction_by_hand() -> None:
    coco = np.zeros((17, 3))
    coco[5] = [-200, 0, 1400]; coco[6] = [200, 0, 1400]      # shoulders, mid (0, 0, 1400)
    coco[3] = [-80, 0, 1600]; coco[4] = [80, 0, 1600]        # ears, centre (0, 0, 1600)
    coco[0] = [0, 100, 1600]                                  # nose
    campus, _ = coco17_to_shelf14(coco, head="campus")
    np.testing.assert_allclose(campus[12], [0, 0, 1500])      # bottom = (m + c)/2
    np.testing.assert_allclose(campus[13], [0, 0, 1700])      # top = bottom + 2 (c - bottom)
    shelf, _ = coco17_to_shelf14(coco, head="shelf")
    top_n = np.array([0, 75, 1400 + 1.5 * 200]); bottom_n = np.array([0, 50, 1500])
    np.testing.assert_allclose(shelf[13], 0.75 * top_n + 0.25 * np.array([0, 0, 1700]))
    np.testing.assert_allclose(shelf[12], 0.75 * bottom_n + 0.25 * np.array([0, 0, 1500]))
    np.testing.assert_array_equal(shelf[:12], coco[[16, 14, 12, 11, 13, 15, 10, 8, 6, 5, 7, 9]])
    via, _ = convert(coco, "coco17", "shelf14")
    np.testing.assert_array_equal(via, shelf)
    with pytest.raises(ValueError, match="3D"):
        coco17_to_shelf14(coco[:, :2], head="shelf")


def test_shelf14_from_real_coco_training_poses_is_plausible() -> None:
    path = DATA / "shelf" / "mmpose_subset" / "panoptic_training_pose.pkl"
    if not path.exists():
        pytest.skip("real data not available")
    with open(path, "rb") as f:  # trusted test file
        poses = np.stack([p["pose"] for p in pickle.load(f)])
    shelf, s = coco17_to_shelf14(poses)
    assert np.all(s == 1)
    assert np.all(shelf[:, 13, 2] > shelf[:, 12, 2])                       # top above bottom head
    assert np.all(shelf[:, 12, 2] > shelf[:, [8, 9], 2].mean(axis=1))      # bottom head above shoulders
    head = np.linalg.norm(shelf[:, 13] - shelf[:, 12], axis=1)
    assert np.all((100 < head) & (head < 400))                               # a head is 10-40 cm
