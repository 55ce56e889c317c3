"""Cameras: the projection convention, against OpenCV and real ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scipy.io

from fastervoxelpose import Camera, CameraRig
from fastervoxelpose.rigs.formats import load_panoptic, load_voxelpose_json

from conftest import PANOPTIC_HD5, data_path, look_at
from reference import project as reference_project


def panoptic_rig() -> CameraRig:
    return load_panoptic(data_path("panoptic", "160906_band1", "calibration_160906_band1.json"), PANOPTIC_HD5)


def test_projection_matches_cv2_on_real_panoptic_hd_cameras(rng):
    rig = panoptic_rig()
    points = rng.uniform([-3000, -4000, 0], [3000, 3000, 1800], (2000, 3))
    for cam in rig:
        pixels, valid = cam.project(points)
        expected, _ = cv2.projectPoints(points, cam.rvec, cam.tvec, cam.K, cam.dist)
        expected = expected.reshape(-1, 2)
        assert valid.sum() > 100
        assert np.abs(pixels[valid] - expected[valid]).max() < 1e-3


def test_projection_matches_the_numpy_reference_everywhere_valid(rng):
    rig = panoptic_rig()
    points = rng.uniform([-8000, -8000, -1000], [8000, 8000, 4000], (5000, 3))
    for cam in rig:
        pixels, valid = cam.project(points)
        unbounded = Camera(cam.R, cam.centre, cam.fx, cam.fy, cam.cx, cam.cy, cam.dist)  # no image bounds
        pixels_all, valid_all = unbounded.project(points)
        ref, ref_valid = reference_project(cam.R, cam.centre, cam.fx, cam.fy, cam.cx, cam.cy, cam.dist, points)
        assert np.array_equal(valid_all, ref_valid)
        assert np.allclose(pixels_all[valid_all], ref[valid_all], rtol=1e-9, atol=1e-6)
        assert not np.any(valid & ~valid_all)


def test_shelf_ground_truth_projects_onto_its_2d_ground_truth():
    rig = load_voxelpose_json(data_path("shelf", "calibration_shelf.json"), image_size=(1032, 776))
    gt = scipy.io.loadmat(data_path("shelf", "mmpose_subset", "actorsGT.mat"))
    actor3d, actor2d = gt["actor3D"][0], gt["actor2D"][0]
    checked = 0
    for a in range(len(actor3d)):
        for f in range(actor3d[a].shape[0]):
            pose = actor3d[a][f][0]
            if pose.size == 0:
                continue
            for v, cam in enumerate(rig):
                pixels, valid = Camera(cam.R, cam.centre, cam.fx, cam.fy, cam.cx, cam.cy, cam.dist).project(pose * 1000)
                expected = actor2d[a][f][0][0][v]
                assert valid.all()
                assert np.abs(pixels - expected).max() < 0.1
                checked += 1
    assert checked >= 20


def test_points_behind_the_camera_are_invalid_and_not_mirrored():
    R = look_at(np.array([0.0, -4000.0, 1500.0]), np.array([0.0, 0.0, 1000.0]))
    cam = Camera.from_rotation_centre(R, [0, -4000, 1500], np.array([[1000, 0, 320], [0, 1000, 240], [0, 0, 1]]))
    front = np.array([[0.0, 0.0, 1000.0]])
    behind = 2 * np.array([0.0, -4000.0, 1500.0]) - front  # mirror image through the centre
    px, ok = cam.project(np.concatenate([front, behind]))
    assert ok.tolist() == [True, False]
    assert np.isnan(px[1]).all()


def test_opencv_and_centre_constructors_agree(rng):
    R = look_at(np.array([3000.0, 1000.0, 2000.0]), np.zeros(3))
    centre = np.array([3000.0, 1000.0, 2000.0])
    K = np.array([[900.0, 0, 640], [0, 910, 360], [0, 0, 1]])
    dist = [-0.2, 0.05, 1e-3, -2e-3, 0.01]
    a = Camera.from_rotation_centre(R, centre, K, dist)
    b = Camera.from_opencv(K, dist, R=R, tvec=-R @ centre)
    c = Camera.from_opencv(K, dist, rvec=cv2.Rodrigues(R)[0].ravel(), tvec=(-R @ centre).reshape(3, 1))
    points = rng.uniform(-1000, 1000, (50, 3))
    for cam in (b, c):
        assert np.allclose(cam.centre, centre) and np.allclose(cam.R, R)
        assert np.allclose(cam.project(points)[0], a.project(points)[0])


def test_rig_json_round_trip(tmp_path):
    rig = panoptic_rig()
    rig.to_json(tmp_path / "rig.json")
    again = CameraRig.from_json(tmp_path / "rig.json")
    assert again.names == rig.names and again.image_sizes == rig.image_sizes
    for a, b in zip(rig, again):
        assert np.array_equal(a.packed(), b.packed())
    assert rig["00_12"].name == "00_12"
    with pytest.raises(KeyError, match="00_99"):
        rig["00_99"]


@pytest.mark.parametrize(
    "kwargs, argument",
    [
        (dict(R=np.eye(3) * 2), "R"),
        (dict(R=np.diag([1.0, 1.0, -1.0])), "R"),
        (dict(centre=[0, 0, np.nan]), "centre"),
        (dict(fx=0.0), "fx"),
        (dict(dist=[0.1, 0.2]), "dist"),
        (dict(image_size=(0, 10)), "image_size"),
    ],
)
def test_bad_camera_parameters_name_the_argument(kwargs, argument):
    base = dict(R=np.eye(3), centre=np.zeros(3), fx=1.0, fy=1.0, cx=0.0, cy=0.0, dist=np.zeros(5))
    base.update(kwargs)
    with pytest.raises(ValueError, match=f"^{argument}"):
        Camera(**base)


def test_rig_rejects_empty_and_duplicate_names():
    cam = Camera(np.eye(3), np.zeros(3), 1.0, 1.0, 0.0, 0.0, name="a")
    with pytest.raises(ValueError, match="cameras"):
        CameraRig(())
    with pytest.raises(ValueError, match="unique"):
        CameraRig((cam, cam))
