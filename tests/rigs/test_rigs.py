"""Rig formats: each reader on the real file, each writer in a round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose import Camera, CameraRig
from fastervoxelpose.rigs.formats import (PANOPTIC_TO_Z_UP, load_canonical, load_opencv_yaml, load_panoptic,
                                         load_pose2sim_toml, load_voxelpose_json, save_canonical,
                                         save_opencv_yaml, save_panoptic, save_pose2sim_toml,
                                         save_voxelpose_json, voxelpose_camera_dict)

from conftest import DATA, PANOPTIC_HD5, need

PANOPTIC_CALIB = DATA / "panoptic" / "160906_band1" / "calibration_160906_band1.json"
DEMO_CALIB = DATA / "panoptic" / "fvp_demo_160906" / "calibration.json"
DEMO_CAMERAS = PANOPTIC_HD5


def random_rig(seed: int = 0, n: int = 4, k3: bool = True) -> CameraRig:
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        angle = 2 * np.pi * i / n
        centre = np.array([4000 * np.cos(angle), 4000 * np.sin(angle), 1500 + 300 * rng.random()])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0, 0, 1.0]); right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        R = np.stack([right, down, forward])
        K = np.array([[1000 + 50 * rng.random(), 0, 960], [0, 1000 + 50 * rng.random(), 540], [0, 0, 1]])
        dist = [-0.2 * rng.random(), 0.05 * rng.random(), 1e-4, -2e-4, 0.01 * rng.random() if k3 else 0.0]
        cams.append(Camera.from_rotation_centre(R, centre, K, dist, image_size=(1920, 1080), name=f"cam_{i:02d}"))
    return CameraRig(tuple(cams))


def assert_same_rig(a: CameraRig, b: CameraRig, tol: float = 1e-9, names: bool = True, sizes: bool = True) -> None:
    assert len(a) == len(b)
    for ca, cb in zip(a, b):
        np.testing.assert_allclose(ca.R, cb.R, atol=tol)
        np.testing.assert_allclose(ca.centre, cb.centre, atol=tol * 1e3)
        np.testing.assert_allclose([ca.fx, ca.fy, ca.cx, ca.cy], [cb.fx, cb.fy, cb.cx, cb.cy], atol=tol)
        np.testing.assert_allclose(ca.dist, cb.dist, atol=tol)
        if names:
            assert ca.name == cb.name
        if sizes:
            assert ca.image_size == cb.image_size
    points = np.random.default_rng(1).uniform([-2000, -2000, 0], [2000, 2000, 2000], (50, 3))
    pa, va = a.project(points)
    pb, vb = b.project(points)
    np.testing.assert_allclose(pa[va], pb[va], atol=1e-4)


# --- real files ------------------------------------------------------------------------------
def test_panoptic_real_file_z_up_mm_and_projects_ground_truth() -> None:
    rig = load_panoptic(need(PANOPTIC_CALIB), DEMO_CAMERAS)
    assert rig.names == DEMO_CAMERAS and rig.image_sizes == [(1920, 1080)] * 5
    for cam in rig:  # cameras hang 1-4 m above the floor, a few metres from the centre
        assert 1000 < cam.centre[2] < 4000 and 1500 < np.linalg.norm(cam.centre[:2]) < 5000
    # The same Panoptic point projects to the same pixel through raw Panoptic and through ours.
    doc = json.loads(PANOPTIC_CALIB.read_text())
    raw = {c["name"]: c for c in doc["cameras"]}["00_03"]
    X_pan = np.array([20.0, -100.0, 30.0])  # cm, y down: a point 1 m above the floor
    x = np.asarray(raw["R"]) @ X_pan + np.asarray(raw["t"]).ravel()
    x = x[:2] / x[2]
    d = raw["distCoef"]; r2 = x @ x; radial = 1 + d[0] * r2 + d[1] * r2 ** 2 + d[4] * r2 ** 3
    xd = x * radial + np.array([2 * d[2] * x[0] * x[1] + d[3] * (r2 + 2 * x[0] ** 2),
                                2 * d[3] * x[0] * x[1] + d[2] * (r2 + 2 * x[1] ** 2)])
    K = np.asarray(raw["K"])
    expected = K[:2, :2] @ xd + K[:2, 2]
    X_ours = 10.0 * PANOPTIC_TO_Z_UP.T @ X_pan
    assert X_ours[2] == pytest.approx(1000.0)
    pixels, valid = rig["00_03"].project(X_ours[None])
    assert valid[0]
    np.testing.assert_allclose(pixels[0], expected, atol=1e-3)


def test_panoptic_unknown_camera_names_file_and_hd_cameras() -> None:
    with pytest.raises(ValueError, match="no camera named '00_99'.*00_00"):
        load_panoptic(need(PANOPTIC_CALIB), ["00_99"])


def test_panoptic_hd_frames_calibration_reads() -> None:
    rig = load_panoptic(need(DATA / "panoptic" / "hd_frames_160422" / "camera_parameters.json"),
                        ["00_03", "00_06", "00_12", "00_13", "00_23"])
    assert len(rig) == 5 and all(c.centre[2] > 500 for c in rig)


# The demo file was written by the official code from the same Panoptic file: R and the centre are
# 3-term float64 dot products (Panoptic R, t, the axis swap and the cm -> mm scale), so the summation
# order of the CPU's BLAS moves them by a few ulps (an AMD EPYC machine gave ...25896 for ...25899).
# 1e-12 relative is ~4,500 ulps of slack for rounding and still 1e-9 mm on a 4 m camera centre:
# any real convention or unit mistake is off by 1e-3 or more.
DERIVED_RTOL = 1e-12
DERIVED_ATOL = 1e-12


def assert_same_nesting_close(got: object, want: object) -> None:
    """Same keys, list lengths and types all the way down; floats equal to DERIVED_RTOL."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and got.keys() == want.keys()
        for key in want:
            assert_same_nesting_close(got[key], want[key])
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want)
        for g, w in zip(got, want):
            assert_same_nesting_close(g, w)
    else:
        assert isinstance(got, (int, float)) and isinstance(want, (int, float))
        assert got == pytest.approx(want, rel=DERIVED_RTOL, abs=DERIVED_ATOL)


def test_demo_calibration_derived_from_panoptic_matches_exactly(tmp_path: Path) -> None:
    rig = load_panoptic(need(PANOPTIC_CALIB), DEMO_CAMERAS)
    expected = json.loads(need(DEMO_CALIB).read_text())["customized_sequence"]
    derived = [voxelpose_camera_dict(c) for c in rig]
    assert_same_nesting_close(derived, expected)
    save_voxelpose_json(rig, tmp_path / "calibration.json", sequence="customized_sequence")
    assert_same_nesting_close(json.loads((tmp_path / "calibration.json").read_text()),
                              json.loads(DEMO_CALIB.read_text()))
    demo = load_voxelpose_json(DEMO_CALIB)
    assert_same_rig(demo, rig, tol=DERIVED_ATOL, names=False, sizes=False)


def test_derived_calibration_tolerance_catches_a_real_mistake() -> None:
    """The tolerance is loose only by rounding: a 1 um move of a camera centre still fails."""
    expected = json.loads(need(DEMO_CALIB).read_text())["customized_sequence"]
    moved = json.loads(json.dumps(expected))
    moved[0]["T"][0][0] += 1e-3
    with pytest.raises(AssertionError):
        assert_same_nesting_close(moved, expected)
    flipped = json.loads(json.dumps(expected))
    flipped[2]["R"][1][2] *= 1 + 1e-9
    with pytest.raises(AssertionError):
        assert_same_nesting_close(flipped, expected)


@pytest.mark.parametrize("name,count,size", [("shelf", 5, (1032, 776)), ("campus", 3, (360, 288))])
def test_shelf_campus_calibration(name: str, count: int, size: tuple[int, int], tmp_path: Path) -> None:
    path = need(DATA / name / f"calibration_{name}.json")
    rig = load_voxelpose_json(path, image_size=size)
    assert len(rig) == count and rig.image_sizes == [size] * count
    assert all(np.all(c.dist == 0) for c in rig)
    if name == "shelf":
        c0 = rig[0]
        assert (c0.fx, c0.fy) == pytest.approx((1063.51, 1071.86), abs=0.01)
        np.testing.assert_allclose(c0.centre, [-1586, -2109, 1104], atol=1.0)
    save_voxelpose_json(rig, tmp_path / "c.json")
    assert_same_rig(load_voxelpose_json(tmp_path / "c.json", image_size=size), rig, tol=0.0)
    assert json.loads((tmp_path / "c.json").read_text()).keys() == json.loads(path.read_text()).keys()


def test_pose2sim_real_rig(tmp_path: Path) -> None:
    path = need(DATA / "pose2sim_balancing" / "S00_Calibration" / "Calib_qualisys.toml")
    rig = load_pose2sim_toml(path)
    assert rig.names == ["cam_01", "cam_02", "cam_03", "cam_04"]
    assert rig.image_sizes == [(1088, 1920)] * 4  # portrait W, H
    for cam in rig:  # z-up world in mm: cameras 1.5-2.5 m high, looking slightly down, at the centre
        assert 1500 < cam.centre[2] < 2500
        assert cam.viewing_direction[2] < 0
        to_centre = -cam.centre[:2] / np.linalg.norm(cam.centre[:2])
        assert cam.viewing_direction[:2] @ to_centre > 0.8
    np.testing.assert_allclose(rig[0].tvec, [321.1048899999996, 956.3320600000009, 2890.7130499999996])
    save_pose2sim_toml(rig, tmp_path / "calib.toml")
    assert_same_rig(load_pose2sim_toml(tmp_path / "calib.toml"), rig, tol=1e-12)


# --- round trips -------------------------------------------------------------------------------
def test_canonical_round_trip_is_exact(tmp_path: Path) -> None:
    rig = random_rig()
    save_canonical(rig, tmp_path / "rig.json")
    back = load_canonical(tmp_path / "rig.json")
    assert_same_rig(back, rig, tol=0.0)


def test_panoptic_round_trip(tmp_path: Path) -> None:
    rig = random_rig(2)
    save_panoptic(rig, tmp_path / "calib.json")
    assert_same_rig(load_panoptic(tmp_path / "calib.json", rig.names), rig, tol=1e-9)


def test_panoptic_real_round_trip(tmp_path: Path) -> None:
    rig = load_panoptic(need(PANOPTIC_CALIB), DEMO_CAMERAS)
    save_panoptic(rig, tmp_path / "calib.json")
    assert_same_rig(load_panoptic(tmp_path / "calib.json", DEMO_CAMERAS), rig, tol=1e-9)


def test_opencv_yaml_round_trip_metres_and_mm(tmp_path: Path) -> None:
    rig = random_rig(3)
    save_opencv_yaml(rig, tmp_path / "intri.yml", tmp_path / "extri.yml")
    text = (tmp_path / "extri.yml").read_text()
    assert "Rot_cam_00" in text and "T_cam_00" in text
    assert_same_rig(load_opencv_yaml(tmp_path / "intri.yml", tmp_path / "extri.yml"), rig, tol=1e-9)
    save_opencv_yaml(rig, tmp_path / "i.yml", tmp_path / "e.yml", units_per_mm=1.0)
    assert_same_rig(load_opencv_yaml(tmp_path / "i.yml", tmp_path / "e.yml", units_per_mm=1.0), rig, tol=1e-9)


def test_opencv_yaml_reads_easymocap_rodrigues_only(tmp_path: Path) -> None:
    """EasyMocap files written by older tools carry only ``R_<name>`` (Rodrigues) and no size."""
    rig = random_rig(4, n=2)
    lines = ["%YAML:1.0", "---", "names:", '   - "cam_00"', '   - "cam_01"']
    ext = list(lines)
    for cam in rig:
        lines += [f"K_{cam.name}: !!opencv-matrix", "   rows: 3", "   cols: 3", "   dt: d",
                  f"   data: [{', '.join(repr(float(v)) for v in cam.K.ravel())}]",
                  f"dist_{cam.name}: !!opencv-matrix", "   rows: 1", "   cols: 5", "   dt: d",
                  f"   data: [{', '.join(repr(float(v)) for v in cam.dist)}]"]
        ext += [f"R_{cam.name}: !!opencv-matrix", "   rows: 3", "   cols: 1", "   dt: d",
                f"   data: [{', '.join(repr(float(v)) for v in cam.rvec)}]",
                f"T_{cam.name}: !!opencv-matrix", "   rows: 3", "   cols: 1", "   dt: d",
                f"   data: [{', '.join(repr(float(v)) for v in cam.tvec / 1000)}]"]
    (tmp_path / "intri.yml").write_text("\n".join(lines) + "\n")
    (tmp_path / "extri.yml").write_text("\n".join(ext) + "\n")
    back = load_opencv_yaml(tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert back.image_sizes == [None, None]
    assert_same_rig(back, rig, tol=1e-9, sizes=False)


def test_pose2sim_round_trip_and_k3_rejected(tmp_path: Path) -> None:
    rig = random_rig(5, k3=False)
    save_pose2sim_toml(rig, tmp_path / "c.toml")
    assert_same_rig(load_pose2sim_toml(tmp_path / "c.toml"), rig, tol=1e-12)
    with pytest.raises(ValueError, match="k3"):
        save_pose2sim_toml(random_rig(5, k3=True), tmp_path / "d.toml")


def test_voxelpose_round_trip_both_layouts(tmp_path: Path) -> None:
    rig = random_rig(6)
    save_voxelpose_json(rig, tmp_path / "a.json")
    save_voxelpose_json(rig, tmp_path / "b.json", sequence="seq")
    for p in ("a.json", "b.json"):
        assert_same_rig(load_voxelpose_json(tmp_path / p, image_size=(1920, 1080)), rig, tol=0.0, names=False)


# --- bad input -------------------------------------------------------------------------------
def test_bad_files_name_the_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"0": {"R": np.eye(3).tolist(), "T": [0, 0, 0], "fx": 1, "fy": 1, "cx": 0}}))
    with pytest.raises(ValueError, match=r"bad\.json.*camera 0.*'cy'"):
        load_voxelpose_json(bad)
    bad.write_text(json.dumps({"0": {"R": [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "T": [0, 0, 0], "fx": 1,
                                     "fy": 1, "cx": 0, "cy": 0}}))
    with pytest.raises(ValueError, match=r"bad\.json.*camera 0.*det"):
        load_voxelpose_json(bad)
    bad.write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match=r"bad\.json.*'format'"):
        load_canonical(bad)
    bad.write_text(json.dumps({"format": "fastervoxelpose.rig/1", "cameras": [{"R": np.eye(3).tolist()}]}))
    with pytest.raises(ValueError, match=r"bad\.json.*cameras\[0\].*'centre_mm'"):
        load_canonical(bad)
    toml = tmp_path / "bad.toml"
    toml.write_text('[cam_01]\nmatrix = [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1]]\nrotation = [0.0, 0.0]\n'
                    'translation = [0.0, 0.0, 1.0]\n')
    with pytest.raises(ValueError, match=r"bad\.toml.*cam_01.*'rotation'"):
        load_pose2sim_toml(toml)
    with pytest.raises(ValueError, match=r"intri\.yml.*cannot be opened"):
        load_opencv_yaml(tmp_path / "intri.yml", tmp_path / "extri.yml")


def test_load_rig_tells_formats_apart(tmp_path: Path) -> None:
    from fastervoxelpose.rigs.formats import load_rig
    rig = random_rig(7, k3=False)
    save_canonical(rig, tmp_path / "rig.json")
    save_pose2sim_toml(rig, tmp_path / "calib.toml")
    save_voxelpose_json(rig, tmp_path / "vp.json")
    save_panoptic(rig, tmp_path / "pan.json")
    (tmp_path / "easymocap").mkdir()
    save_opencv_yaml(rig, tmp_path / "easymocap" / "intri.yml", tmp_path / "easymocap" / "extri.yml")
    assert_same_rig(load_rig(tmp_path / "rig.json"), rig, tol=0.0)
    assert_same_rig(load_rig(tmp_path / "calib.toml"), rig, tol=1e-12)
    assert_same_rig(load_rig(tmp_path / "vp.json", image_size=(1920, 1080)), rig, tol=0.0, names=False)
    assert_same_rig(load_rig(tmp_path / "pan.json", names=rig.names), rig, tol=1e-9)
    assert_same_rig(load_rig(tmp_path / "easymocap"), rig, tol=1e-9)
    with pytest.raises(ValueError, match="^names: a Panoptic calibration holds many cameras"):
        load_rig(tmp_path / "pan.json")
    (tmp_path / "rig.txt").write_text("not a rig")
    with pytest.raises(ValueError, match="unknown rig format"):
        load_rig(tmp_path / "rig.txt")
    with pytest.raises(FileNotFoundError, match="^path: .*nope.json does not exist"):
        load_rig(tmp_path / "nope.json")


def test_load_rig_takes_builtin_names_and_an_explicit_format(tmp_path: Path) -> None:
    from fastervoxelpose.rigs.formats import BUILTIN_RIGS, DATA_DIR, load_rig
    for name, file in BUILTIN_RIGS.items():
        assert_same_rig(load_rig(f"builtin:{name}"), load_rig(DATA_DIR / file), tol=0.0)
    with pytest.raises(ValueError, match=r"^path: unknown built-in rig 'gym' \(known: \['campus', 'panoptic', 'shelf'\]\)"):
        load_rig("builtin:gym")
    rig = random_rig(3, k3=False)
    save_pose2sim_toml(rig, tmp_path / "calib.toml")
    assert_same_rig(load_rig(tmp_path / "calib.toml", format="pose2sim"), rig, tol=1e-12)
    save_panoptic(rig, tmp_path / "pan.json")
    assert_same_rig(load_rig(tmp_path / "pan.json", names=rig.names, format="panoptic"), rig, tol=1e-9)
    with pytest.raises(ValueError, match=r"^format: expected one of \('auto', "):
        load_rig(tmp_path / "calib.toml", format="yaml")
