"""Datasets on the real files: Panoptic (body3DScene + calibration) and Shelf/Campus (actorsGT)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose.datasets import PanopticSequence, ShelfCampus, panoptic_to_world_mm, read_actors_gt
from fastervoxelpose.datasets.shelf_campus import SPECS

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not available: {path}")
    return path


def shelf(name: str = "shelf", **kw) -> ShelfCampus:
    sub = need(DATA / name / "mmpose_subset")
    return ShelfCampus(sub / "actorsGT.mat", DATA / name / f"calibration_{name}.json", name,
                       predictions=sub / f"pred_{name}_maskrcnn_hrnet_coco.pkl", **kw)


def test_panoptic_to_world_mm_axis_change() -> None:
    np.testing.assert_allclose(panoptic_to_world_mm([1.0, 2.0, 3.0]), [10.0, 30.0, -20.0])


def test_panoptic_sequence_frames_poses_and_heatmaps() -> None:
    seq = PanopticSequence(need(DATA / "panoptic" / "160906_band1"))
    assert seq.frames == (168, 169) and len(seq) == 2 and seq.rig.names[0] == "00_03"
    frame = seq[0]
    assert frame.skeleton == "panoptic15" and frame.poses_mm.shape == (3, 15, 3)
    raw = json.loads((DATA / "panoptic/160906_band1/hdPose3d_stage1_coco19/body3DScene_00000168.json").read_text())
    j = np.asarray(raw["bodies"][0]["joints19"]).reshape(19, 4)
    np.testing.assert_allclose(frame.poses_mm[0, 0], 10 * np.array([j[0, 0], j[0, 2], -j[0, 1]]))
    # z up, mm: necks above hips above ankles, ankles near the floor, people inside an 8 m room
    p = frame.poses_mm
    assert np.all(p[:, 0, 2] > p[:, 2, 2]) and np.all(p[:, 2, 2] > p[:, [8, 14], 2].max(1))
    assert np.all(np.abs(p[:, [8, 14], 2]) < 250) and np.all(np.abs(p[..., :2]) < 4000)
    assert frame.image_paths[0].endswith("hdImgs/00_03/00_03_00000168.jpg")
    hm = seq.heatmaps(frame)
    assert hm.shape == (5, 128, 240, 15) and hm.dtype == np.float32
    # the dome's cameras see nearly every joint of the three people
    assert (hm.reshape(5, -1, 15).max(axis=1) > 0.99).mean() > 0.9
    assert len(list(seq)) == 2
    assert PanopticSequence(DATA / "panoptic" / "160906_band2", joints=19)[1].poses_mm.shape[1:] == (19, 3)


def test_panoptic_images_are_optional_but_can_be_required() -> None:
    root = need(DATA / "panoptic" / "160906_band1")
    assert len(PanopticSequence(root, require_images=True)) == 0   # no hdImgs/ in the test data
    assert len(PanopticSequence(root, interval=2)) == 1


def test_panoptic_heatmap_peaks_match_projection() -> None:
    seq = PanopticSequence(need(DATA / "panoptic" / "160906_band2"))
    frame = seq[0]
    hm = seq.heatmaps(frame)
    px, ok = seq.rig[2].project(frame.poses_mm[0])
    geo_px = (px * 512 / 1080 + [24.888888, 0]) / 4   # the letterbox numbers of reference §1.4
    for jnt in range(15):
        if ok[jnt] and frame.visibility[0, jnt] > 0.1:
            x, y = np.floor(geo_px[jnt]).astype(int)
            assert hm[2, y, x, jnt] > 0.99


def test_shelf_actors_gt_projects_onto_its_2d_ground_truth() -> None:
    ds = shelf()
    assert ds.poses_mm.shape == (4, 3, 14, 3) and ds.present.sum() == 6
    errors = []
    for a, f in zip(*np.nonzero(ds.present)):
        pixels, _ = ds.rig.project(ds.poses_mm[a, f])
        errors.append(np.abs(pixels - ds.pixels_gt[a, f]).max())
    assert max(errors) < 0.1


def test_campus_actors_gt_projects_within_3px() -> None:
    ds = shelf("campus")
    a, f = np.nonzero(ds.present)
    pixels, _ = ds.rig.project(ds.poses_mm[a[0], f[0]])
    assert np.abs(pixels - ds.pixels_gt[a[0], f[0]]).max() < 3.0


def test_shelf_frames_heatmaps_from_gt_and_detections() -> None:
    ds = shelf()
    frame = ds[1]
    assert frame.poses_mm.shape == (2, 14, 3) and list(frame.person_ids) == [0, 2]
    assert np.all(frame.poses_mm[:, 13, 2] > frame.poses_mm[:, 0, 2] + 1000)   # z up, mm
    hm = ds.heatmaps_from_ground_truth(frame)
    assert hm.shape == (5, 152, 200, 14)
    assert np.all(hm.max(axis=(1, 2)).mean(axis=0) > 0.5)
    assert len(frame.detections) == 5 and frame.detections[0].shape[1:] == (17, 3)
    hd = ds.heatmaps_from_detections(frame)
    assert hd.shape == (5, 152, 200, 17) and hd.max() == 1.0
    geo = ds.geometries()[0]
    np.testing.assert_allclose(geo.image_to_heatmap, [[0.775194 / 4, 0, 0], [0, 0.775194 / 4, 3.2248 / 4]], atol=1e-4)
    assert SPECS["campus"].test_frames[:1] == (350,) and len(SPECS["campus"].test_frames) == 222


def test_bad_inputs_name_the_file(tmp_path: Path) -> None:
    (tmp_path / "x.mat").write_text("not a mat")
    with pytest.raises(ValueError, match=r"x\.mat"):
        read_actors_gt(tmp_path / "x.mat")
    with pytest.raises(ValueError, match="frames"):
        shelf(frames=[5])
