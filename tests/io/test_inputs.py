"""2D inputs -> heatmaps: the Gaussian renderer and the keypoint readers on the real files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose.core.geometry import HeatmapGeometry
from fastervoxelpose.core.heatmap_render import person_sigmas, render_heatmaps, render_view
from fastervoxelpose.io.keypoints import (OpenPoseFolders, frame_number, heatmaps_from_keypoints,
                                       read_coco_keypoints, read_openpose_json, read_voxelpose_predictions,
                                       to_model_joints)
from fastervoxelpose.rigs.formats import load_pose2sim_toml

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
P2S = DATA / "pose2sim_balancing"
P2S_POSE = P2S / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial" / "pose"


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not available: {path}")
    return path


# --- renderer ----------------------------------------------------------------------------------
def test_sigma_follows_person_size_formula() -> None:
    small = np.array([[[10, 10], [20, 30]]], dtype=float)     # extent 20 -> clipped to 48
    mid = np.array([[[0, 0], [60, 100]]], dtype=float)        # extent 100
    big = np.array([[[0, 0], [300, 10]]], dtype=float)        # extent 300 -> clipped to 192
    s = person_sigmas(np.concatenate([small, mid, big]), 3.0)
    np.testing.assert_allclose(s, [3 * np.sqrt(0.5), 3 * np.sqrt(2 * 100 ** 2 / 96 ** 2), 3 * np.sqrt(8)])


def test_gaussian_at_integer_pixel_with_truncation_and_amplitude() -> None:
    pts = np.array([[[20.7, 10.2], [5.0, 5.0]], [[40.0, 30.0], [np.nan, np.nan]]])
    hm = render_view(pts, (64, 48), sigma=2.0, amplitude=np.array([[0.8, 1.0], [1.0, 1.0]]))
    assert hm.shape == (48, 64, 2) and hm.dtype == np.float32
    y, x = np.unravel_index(np.argmax(hm[..., 0]), hm.shape[:2])
    assert (x, y) in {(20, 10), (40, 30)}
    assert hm[10, 20, 0] == pytest.approx(0.8) and hm[30, 40, 0] == pytest.approx(1.0)
    s = person_sigmas(pts, 2.0)[0]
    assert hm[10, 21, 0] == pytest.approx(0.8 * np.exp(-1 / (2 * s * s)), rel=1e-6)
    r = int(3 * s)
    assert hm[10, 20 + r, 0] > 0 and hm[10, 20 + r + 1, 0] == 0   # square patch of half-width 3 sigma
    assert hm[..., 1].max() == pytest.approx(1.0) and np.count_nonzero(hm[..., 1] == hm[..., 1].max()) == 1


def test_people_combine_by_max_and_clip() -> None:
    pts = np.array([[[10.0, 10.0]], [[11.0, 10.0]]])
    hm = render_view(pts, (32, 32), amplitude=np.array([[0.5], [0.6]]))
    assert hm.max() == pytest.approx(0.6) and hm[10, 10, 0] > 0.5
    hm = render_view(pts, (32, 32), amplitude=np.array([[1.5], [0.1]]))
    assert hm.max() == 1.0


def test_subpixel_option_centres_exactly() -> None:
    hm = render_view(np.array([[[10.5, 10.0]]]), (32, 32), subpixel=True)
    assert hm[10, 10, 0] == pytest.approx(hm[10, 11, 0])


def test_render_heatmaps_applies_geometry_and_visibility() -> None:
    geo = HeatmapGeometry.letterbox((1920, 1080), (960, 512), (240, 128))
    pix = np.array([[[960.0, 540.0], [2500.0, 540.0], [100.0, 100.0]]])
    hm = render_heatmaps([pix, pix[:0]], [geo, geo], visible=[np.array([[True, True, False]]), None])
    assert hm.shape == (2, 128, 240, 3)
    c = geo.image_to_heatmap_points(pix[0, :1])[0]
    assert hm[0, int(c[1]), int(c[0]), 0] == pytest.approx(1.0)
    assert hm[0, ..., 1].max() == 0 and hm[0, ..., 2].max() == 0 and hm[1].max() == 0


# --- readers ----------------------------------------------------------------------------------
def test_openpose_real_folders_body25b_to_coco17_heatmaps() -> None:
    folders = [need(P2S_POSE / f"cam0{i}_json") for i in range(1, 5)]
    op = OpenPoseFolders.open(folders)
    assert len(op) == 100 and op.frames[0] == frame_number(next(iter(sorted(folders[0].glob("*.json")))))
    views = op.read(op.frames[10])
    assert len(views) == 4 and all(v.shape[1:] == (25, 3) for v in views)
    assert all(1 <= v.shape[0] <= 2 for v in views)
    rig = load_pose2sim_toml(P2S / "S00_Calibration" / "Calib_qualisys.toml")
    for v, cam in zip(views, rig):  # detections lie inside the portrait 1088 x 1920 images
        ok = v[..., 2] > 0
        assert np.all((v[ok, 0] >= 0) & (v[ok, 0] < 1088) & (v[ok, 1] >= 0) & (v[ok, 1] < 1920))
        best = v[np.argmax(v[..., 2].sum(1))]
        assert best[18, 1] < best[0, 1] < best[17, 1] < best[15, 1]  # head top, nose, upper neck, ankle
    geos = [HeatmapGeometry.letterbox(cam.image_size, (512, 960), (128, 240)) for cam in rig]
    hm = heatmaps_from_keypoints(views, geos, "body25b", "coco17")
    assert hm.shape == (4, 240, 128, 17) and hm.dtype == np.float32
    assert (hm.reshape(4, -1, 17).max(axis=1) > 0.99).mean() > 0.9
    hm_s = heatmaps_from_keypoints(views, geos, "body25b", "coco17", use_scores=True)
    assert 0.3 < hm_s.max() < 1.0


def test_openpose_bad_file_names_field(tmp_path: Path) -> None:
    (tmp_path / "a_000001.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [1, 2, 3, 4]}]}))
    with pytest.raises(ValueError, match=r"a_000001\.json.*pose_keypoints_2d.*75"):
        read_openpose_json(tmp_path / "a_000001.json")
    (tmp_path / "b_000001.json").write_text(json.dumps({"version": 1.3}))
    with pytest.raises(ValueError, match=r"b_000001\.json.*'people'"):
        read_openpose_json(tmp_path / "b_000001.json")


def test_body25_to_panoptic15_uses_neck_and_midhip() -> None:
    kp = np.random.default_rng(0).uniform(0, 500, (2, 25, 3))
    kp[..., 2] = 0.9
    kp[1, 1, 2] = 0.0  # second person: no neck -> derived neck missing
    px, s = to_model_joints(kp, "body25", "panoptic15")
    np.testing.assert_array_equal(px[0, 0], kp[0, 1, :2])   # BODY_25 has a neck
    np.testing.assert_array_equal(px[0, 2], kp[0, 8, :2])   # and a mid-hip
    assert np.isnan(px[1, 0]).all() and s[1, 0] == 0


def test_coco_keypoint_json_ground_truth_and_results(tmp_path: Path) -> None:
    kps = np.random.default_rng(1).uniform(0, 100, (3, 17, 3)).round(2)
    kps[..., 2] = 2; kps[0, 4, 2] = 0
    gt = {"images": [{"id": 7, "file_name": "cam0/000007.jpg"}, {"id": 8, "file_name": "cam1/000007.jpg"}],
          "annotations": [{"image_id": 7, "keypoints": kps[0].ravel().tolist()},
                          {"image_id": 7, "keypoints": kps[1].ravel().tolist()},
                          {"image_id": 8, "keypoints": kps[2].ravel().tolist()}]}
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    out = read_coco_keypoints(tmp_path / "gt.json")
    assert out[7].shape == (2, 17, 3) and out[8].shape == (1, 17, 3)
    np.testing.assert_allclose(out[7][1, :, :2], kps[1, :, :2])
    assert out[7][0, 4, 2] == 0 and out[7][0, 3, 2] == 1
    assert set(read_coco_keypoints(tmp_path / "gt.json", by="file_name")) == {"cam0/000007.jpg", "cam1/000007.jpg"}
    res = [{"image_id": 3, "category_id": 1, "keypoints": kps[0].ravel().tolist(), "score": 0.9}]
    (tmp_path / "res.json").write_text(json.dumps(res))
    np.testing.assert_allclose(read_coco_keypoints(tmp_path / "res.json")[3][0], kps[0])
    (tmp_path / "bad.json").write_text(json.dumps({"annotations": [{"image_id": 1}]}))
    with pytest.raises(ValueError, match=r"bad\.json.*annotations\[0\].*'keypoints'"):
        read_coco_keypoints(tmp_path / "bad.json")


def test_voxelpose_prediction_pickle_real_shelf_subset() -> None:
    preds = read_voxelpose_predictions(need(DATA / "shelf" / "mmpose_subset" / "pred_shelf_maskrcnn_hrnet_coco.pkl"))
    assert set(c for c, _ in preds) == {0, 1, 2, 3, 4}
    arr = next(iter(preds.values()))
    assert arr.ndim == 3 and arr.shape[1:] == (17, 3)
    allp = np.concatenate([p for p in preds.values() if len(p)])
    assert np.all((allp[..., 0] > -50) & (allp[..., 0] < 1082) & (allp[..., 1] > -50) & (allp[..., 1] < 826))
    geo = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    frame = sorted(f for _, f in preds)[0]
    views = [preds.get((c, frame), np.zeros((0, 17, 3))) for c in range(5)]
    hm = heatmaps_from_keypoints(views, [geo] * 5, "coco17", "coco17")
    assert hm.shape == (5, 152, 200, 17) and hm.max() == 1.0
    campus = read_voxelpose_predictions(need(DATA / "campus" / "mmpose_subset" / "pred_campus_maskrcnn_hrnet_coco.pkl"))
    assert all(v.shape == (0, 17, 3) for v in campus.values())


def test_pose2sim_rig_and_openpose_detections_agree_by_triangulation() -> None:
    """The TOML rig (portrait sizes, Rodrigues, metres -> mm, z up) and the OpenPose reader are
    consistent: DLT triangulation of one real frame reprojects within ~15 px and stands upright."""
    rig = load_pose2sim_toml(need(P2S / "S00_Calibration" / "Calib_qualisys.toml"))
    op = OpenPoseFolders.open([P2S_POSE / f"cam0{i}_json" for i in range(1, 5)])
    best = [v[np.argmax(v[..., 2].sum(1))] for v in op.read(op.frames[30])]
    projections = [c.K @ np.hstack([c.R, c.tvec[:, None]]) for c in rig]
    points, errors = {}, []
    for j in range(25):
        rows = []
        for P, b in zip(projections, best):
            if b[j, 2] > 0.3:
                rows += [b[j, 0] * P[2] - P[0], b[j, 1] * P[2] - P[1]]
        if len(rows) < 4:
            continue
        x = np.linalg.svd(np.asarray(rows))[2][-1]
        points[j] = x[:3] / x[3]
        for cam, b in zip(rig, best):
            if b[j, 2] > 0.3:
                errors.append(np.linalg.norm(cam.project(points[j][None])[0][0] - b[j, :2]))
    assert len(points) > 20 and np.mean(errors) < 25.0
    assert points[18][2] - min(points[15][2], points[16][2]) > 1200      # head top 1.2 m above the lower ankle
    assert -100 < min(points[15][2], points[16][2]) < 250                # an ankle near the floor
