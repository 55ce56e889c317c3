"""Metrics on hand-computed cases: Panoptic AP / recall / MPJPE (§12.1), PCP3D (§12.2), HDN."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fastervoxelpose.evaluation.metrics import (PCP3D, PCP_PARTS, PanopticAP, average_precision, detection_metrics,
                                     ground_box_iou, match_by_distance, mpjpe_matrix, part_correct)
from fastervoxelpose.core.skeletons import coco17_to_shelf14


def person(offset=(0.0, 0.0, 0.0), joints=3) -> np.ndarray:
    base = np.array([[0.0, 0.0, 1000.0], [0.0, 0.0, 1500.0], [200.0, 0.0, 1500.0]])[:joints]
    return base + np.asarray(offset)


def test_mpjpe_matrix_uses_visible_joints_only():
    gt = person()[None]
    pred = (person() + np.array([[30.0, 0, 0], [0, 40.0, 0], [0, 0, 300.0]]))[None]
    assert mpjpe_matrix(pred, gt)[0, 0] == pytest.approx((30 + 40 + 300) / 3)
    vis = np.array([[1.0, 0.5, 0.05]])  # the last joint is under the 0.1 threshold
    assert mpjpe_matrix(pred, gt, vis)[0, 0] == pytest.approx(35.0)
    assert math.isinf(mpjpe_matrix(pred, gt, np.zeros((1, 3)))[0, 0])


def test_average_precision_by_hand():
    # 3 GT; records by score: TP(gt0), FP (error 60 > 50), TP(gt1), duplicate of gt1 (FP)
    errors = np.array([10.0, 60.0, 20.0, 5.0])
    ids = np.array([0, 2, 1, 1])
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    ap, rec = average_precision(errors, ids, scores, total_gt=3, threshold=50.0)
    # tp cum 1,1,2,2; fp cum 0,1,1,2; recall 1/3,1/3,2/3,2/3; precision 1, .5, 2/3, .5
    # monotone: 1, 2/3, 2/3, .5 -> AP = 1/3 * 1 + 1/3 * 2/3
    eps = 1e-5
    r1, r2 = 1 / (3 + eps), 2 / (3 + eps)
    p1, p3 = 1 / (1 + eps), 2 / (3 + eps)
    assert ap == pytest.approx(r1 * p1 + (r2 - r1) * p3, abs=1e-9)
    assert rec == pytest.approx(r2)
    # threshold 100: record 2 becomes a TP for gt2 -> every GT found with precision 1 up to 3 TP
    ap100, rec100 = average_precision(errors, ids, scores, 3, 100.0)
    assert rec100 == pytest.approx(3 / (3 + eps)) and ap100 == pytest.approx(1.0, abs=1e-4)
    assert average_precision(np.zeros(0), np.zeros(0), np.zeros(0), 2, 25.0) == (0.0, 0.0)


def test_panoptic_ap_frames_recall_and_mpjpe():
    ev = PanopticAP()
    gt = np.stack([person(), person((2000, 0, 0))])
    pred = np.stack([person((10, 0, 0)), person((2000, 40, 0)), person((2000, 0, 30))])
    ev.add_frame(pred, [0.9, 0.5, 0.8], gt)          # errors 10 (gt0), 40 (gt1), 30 (gt1)
    ev.add_frame(np.zeros((0, 3, 3)), [], gt)       # a frame with no prediction: two misses
    ev.add_frame(person((5000, 0, 0))[None], [0.95], np.zeros((0, 3, 3)))  # a prediction with no GT
    r = ev.compute()
    assert r["ground_truth"] == 4 and r["predictions"] == 4 and r["frames"] == 3
    # order: FP(no gt) .95, gt0 (10) .9, gt1 (30) .8, dup gt1 .5
    assert r["recall@25"] == pytest.approx(1 / (4 + 1e-5))
    assert r["recall@50"] == pytest.approx(2 / (4 + 1e-5))
    # MPJPE@500: greedy in score order -> 10 and 30 (the 40 mm duplicate is dropped)
    assert r["mpjpe@500"] == pytest.approx(20.0)
    assert r["recall@500"] == pytest.approx(2 / (4 + 1e-5))
    # AP@50: precision after each record 0, .5, 2/3, .5 -> monotone 2/3, 2/3, 2/3, .5; recall 0,.25,.5,.5
    eps = 1e-5
    assert r["ap@50"] == pytest.approx(0.5 / (1 + eps / 4) * (2 / (3 + eps)), rel=1e-6)
    assert r["mean_ap"] == pytest.approx(np.mean([r[f"ap@{t}"] for t in (25, 50, 75, 100, 125, 150)]))
    assert math.isinf(PanopticAP().compute()["mpjpe@500"])
    with pytest.raises(ValueError, match="scores"):
        ev.add_frame(pred, [0.1], gt)


def shelf_actor(x: float = 0.0) -> np.ndarray:
    """A Shelf-14 person, every part 400-500 mm long."""
    p = np.array([[-100, 0, 100], [-100, 0, 500], [-100, 0, 950], [100, 0, 950], [100, 0, 500], [100, 0, 100],
                  [-300, 0, 900], [-300, 0, 1200], [-200, 0, 1450], [200, 0, 1450], [300, 0, 1200], [300, 0, 900],
                  [0, 0, 1550], [0, 0, 1800.0]])
    return p + np.array([x, 0, 0])


def test_part_rule_and_torso():
    gt = shelf_actor()
    pred = gt.copy()
    pred[0] += [0, 199.0, 0]                # R-ankle: part (0, 1) is 400 long -> (199 + 0)/2 < 200: right
    assert part_correct(pred, gt, (0, 1))
    pred[0] += [0, 202.0, 0]                # (401)/2 = 200.5 > 200: wrong
    assert not part_correct(pred, gt, (0, 1))
    pred = gt.copy()
    pred[2] += [0, 0, 700.0]; pred[3] += [0, 0, 700.0]  # hips up 700: torso (hip mid -> 12) length 600
    assert not part_correct(pred, gt, PCP_PARTS[9])  # (700 + 0)/2 = 350 > 300


def test_pcp3d_per_actor_groups_and_empty_frames():
    ev = PCP3D(num_actors=3, pred_skeleton="shelf14", average_actors=(0, 1, 2))
    a0, a1 = shelf_actor(0), shelf_actor(3000)
    bad = a1.copy()
    bad[6] += [0, 0, 400.0]                 # R-wrist off by 400: lower arm (6,7) wrong
    ev.add_frame(np.stack([a0, bad]), np.stack([a0, a1]), [0, 1])
    ev.add_frame(np.zeros((0, 14, 3)), np.stack([a0]), [0])  # no prediction: actor 0's 10 parts are misses
    r = ev.compute()
    assert r["pcp_per_actor"][0] == pytest.approx(0.5)  # 10 of 20 parts
    assert r["pcp_per_actor"][1] == pytest.approx(0.9)
    assert r["frames"] == [2.0, 1.0, 0.0]
    assert r["average"] == pytest.approx(0.7)          # actor 2 never seen: left out of the mean
    assert r["groups"]["lower_arms"] == pytest.approx(np.mean([0.5, 0.5, 0.0, 1.0]))
    assert r["groups"]["head"] == pytest.approx(0.75)
    assert r["recall@500"] == pytest.approx(2 / 3)


def test_pcp3d_converts_coco17_with_the_head_correction():
    rng = np.random.default_rng(0)
    coco = rng.uniform(-500, 500, (1, 17, 3)) + [0, 0, 1000]
    gt14, _ = coco17_to_shelf14(coco, head="shelf")
    ev = PCP3D(num_actors=1, head="shelf", average_actors=(0,))
    ev.add_frame(coco, gt14, [0])
    assert ev.compute()["average"] == pytest.approx(1.0)
    wrong_head = PCP3D(num_actors=1, head="campus", average_actors=(0,))
    wrong_head.add_frame(coco, gt14, [0])
    assert wrong_head.compute()["pcp_per_part"][0][8] <= 1.0  # runs; the head part may differ
    with pytest.raises(ValueError, match="predictions"):
        ev.add_frame(np.zeros((1, 14, 3)), gt14, [0])


def test_box_iou_and_detection_metrics():
    assert ground_box_iou([0, 0], [2, 2], [1, 0], [2, 2]) == pytest.approx(2 / 6)
    assert ground_box_iou([0, 0], [2, 2], [5, 0], [2, 2]) == 0.0
    pairs = match_by_distance(np.array([[0, 0, 0], [100, 0, 0.0]]), np.array([[90, 0, 0], [1000, 0, 0.0]]), 500)
    assert pairs == [(1, 0, 10.0)]
    pred = [np.array([[0, 0, 1000.0], [3000, 0, 1000.0], [9000, 0, 1000.0]]), np.zeros((0, 3))]
    gt = [np.array([[30, 40, 1000.0], [3000, 0, 1300.0]]), np.array([[0, 0, 1000.0]])]
    pb = [np.array([[800, 800.0], [800, 800], [800, 800]]), np.zeros((0, 2))]
    gb = [np.array([[800, 800.0], [400, 800]]), np.array([[800, 800.0]])]
    m = detection_metrics(pred, gt, pb, gb)
    assert m["root_error"] == pytest.approx((50 + 300) / 2)
    assert m["root_error_xy"] == pytest.approx(25.0)
    assert m["precision"] == pytest.approx(2 / 3) and m["recall"] == pytest.approx(2 / 3)
    iou_shift = (770 * 760) / (2 * 640000 - 770 * 760)
    assert m["box_iou"] == pytest.approx((iou_shift + 0.5) / 2)
    empty = detection_metrics([np.zeros((0, 3))], [np.zeros((1, 3))])
    assert empty["recall"] == 0.0 and math.isnan(empty["root_error"])
