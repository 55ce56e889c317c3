"""Rig check: real rigs pass; typical convention mistakes are caught."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fastervoxelpose import Camera, CameraRig, Space
from fastervoxelpose.rigs.check import check_rig
from fastervoxelpose.rigs.formats import load_panoptic, load_pose2sim_toml, load_voxelpose_json

from conftest import DATA, PANOPTIC_HD5, need

PANOPTIC = DATA / "panoptic" / "160906_band1" / "calibration_160906_band1.json"
CAMS = PANOPTIC_HD5


def test_real_rigs_pass() -> None:
    rig = load_panoptic(need(PANOPTIC), CAMS)
    report = check_rig(rig, Space((8000.0, 8000.0, 2000.0), (0.0, -500.0, 800.0), (80, 80, 20)))
    assert report.warnings == [] and report.seen_by_2 > 0.5
    assert all(c.angle_to_space_deg < 45 for c in report.cameras)
    assert "seen by >= 2 cameras" in report.text()
    shelf = load_voxelpose_json(need(DATA / "shelf" / "calibration_shelf.json"), image_size=(1032, 776))
    r = check_rig(shelf, Space((8000.0, 8000.0, 2000.0), (450.0, -320.0, 800.0), (80, 80, 20)))
    assert r.warnings == [] and r.seen_by_2 > 0.5
    p2s = load_pose2sim_toml(need(DATA / "pose2sim_balancing" / "S00_Calibration" / "Calib_qualisys.toml"))
    r = check_rig(p2s, Space((2000.0, 2000.0, 2000.0), (0.0, 0.0, 1000.0), (20, 20, 20)))
    assert r.warnings == [] and r.seen_by_2 > 0.9


def test_unconverted_panoptic_world_is_below_the_floor() -> None:
    doc = json.loads(need(PANOPTIC).read_text())
    raw = {c["name"]: c for c in doc["cameras"]}
    cams = [Camera.from_opencv(np.asarray(raw[n]["K"]), raw[n]["distCoef"], R=np.asarray(raw[n]["R"]),
                               tvec=10 * np.asarray(raw[n]["t"]).ravel(), image_size=(1920, 1080), name=n) for n in CAMS]
    r = check_rig(CameraRig(tuple(cams)), Space((8000.0, 8000.0, 2000.0), (0.0, -500.0, 800.0), (80, 80, 20)))
    assert any("below the floor" in w and "z-up" in w for w in r.warnings)


def test_transposed_rotation_faces_away_and_space_unseen() -> None:
    rig = load_panoptic(need(PANOPTIC), CAMS)
    bad = CameraRig(tuple(Camera.from_rotation_centre(c.R.T, c.centre, c.K, c.dist, image_size=c.image_size,
                                                      name=c.name) for c in rig))
    r = check_rig(bad, Space((8000.0, 8000.0, 2000.0), (0.0, -500.0, 800.0), (80, 80, 20)))
    assert any("faces away" in w for w in r.warnings)
    far = check_rig(rig, Space((1000.0, 1000.0, 1000.0), (60000.0, 0.0, 500.0), (10, 10, 10)))
    assert any("no camera sees" in w or "faces away" in w for w in far.warnings + far.errors)


def test_metres_and_centimetres_are_flagged() -> None:
    rig = load_panoptic(need(PANOPTIC), CAMS)
    for factor, word in ((1e-3, "metres"), (1e-1, "centimetres")):
        scaled = CameraRig(tuple(Camera.from_rotation_centre(c.R, c.centre * factor, c.K, c.dist,
                                                             image_size=c.image_size, name=c.name) for c in rig))
        space = Space((8000 * factor, 8000 * factor, 2000 * factor), (0.0, -500 * factor, 800 * factor), (8, 8, 4))
        r = check_rig(scaled, space)
        assert any(word in w for w in r.warnings + r.errors), (r.warnings, r.errors)
        assert (word == "metres") == any("metres" in e for e in r.errors)  # metres: fatal for infer


def test_low_two_view_coverage_and_missing_sizes_warn() -> None:
    rig = load_panoptic(need(PANOPTIC), CAMS)
    huge = check_rig(rig, Space((40000.0, 40000.0, 2000.0), (0.0, 0.0, 800.0), (10, 10, 4)))
    assert any(">= 2 cameras" in w for w in huge.warnings)
    nosize = CameraRig(tuple(Camera.from_rotation_centre(c.R, c.centre, c.K, c.dist, name=c.name) for c in rig))
    r = check_rig(nosize)
    assert r.seen_by_2 is None and any("image_size" in w for w in r.warnings)
