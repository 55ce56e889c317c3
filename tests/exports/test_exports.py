"""Trajectories, smoothing and the TRC / C3D / BVH / CSV exports, read back with independent
readers (ezc3d, bvhio, numpy / csv) and checked on the real Pose2Sim trial."""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import butter, filtfilt

from fastervoxelpose.exports import FORMATS, export, read_trc, write_c3d, write_csv, write_trc
from fastervoxelpose.exports.bvh import bvh_skeleton, forward_kinematics, solve_rotations, write_bvh
from fastervoxelpose.exports.markers import MARKER_NAMES, marker_set, world_to_y_up, y_up_to_world
from fastervoxelpose.rigs.formats import load_pose2sim_toml
from fastervoxelpose.io.keypoints import read_openpose_json
from fastervoxelpose.core.skeletons import convert, get_skeleton
from fastervoxelpose.tracking.smoothing import ButterworthConfig, butterworth, segments
from fastervoxelpose.tracking.trajectories import Trajectory, collect_trajectories

from conftest import data_path

TRIAL = ("pose2sim_balancing", "S00_P00_SingleParticipant", "S00_P00_T01_BalancingTrial")
POSE2SIM_TRC = TRIAL + ("pose-3d", "S00_P00_T01_BalancingTrial_0-100.trc")


def pose2sim_trajectory() -> Trajectory:
    """Pose2Sim's own triangulation of the real trial (21 markers, 100 frames, 60 fps, not
    filtered) as a HALPE_26 track in world mm: eyes and ears never seen, the mid-hip the mean of
    the hips."""
    ref = read_trc(data_path(*POSE2SIM_TRC))
    sk = get_skeleton("halpe26")
    by_marker = {MARKER_NAMES[j]: i for i, j in enumerate(sk.joints)}
    joints = np.full((len(ref.frame), sk.num_joints, 3), np.nan)
    world = y_up_to_world(ref.positions) * 1000.0
    for m, name in enumerate(ref.names):
        joints[:, by_marker[name]] = world[:, m]
    joints[:, sk.index("mid_hip")] = (joints[:, sk.index("l_hip")] + joints[:, sk.index("r_hip")]) / 2
    conf = np.where(np.all(np.isfinite(joints), axis=-1), 0.9, 0.0)
    return Trajectory(0, "halpe26", ref.frame - 1, joints, conf)


def acceleration_mm(joints: np.ndarray) -> float:
    """Mean frame-to-frame acceleration |x[t+1] - 2 x[t] + x[t-1]| over joints and frames, mm/frame^2."""
    a = np.linalg.norm(joints[2:] - 2 * joints[1:-1] + joints[:-2], axis=-1)
    return float(np.nanmean(a))


def random_track(seed: int = 0, T: int = 40, skeleton: str = "coco17", track_id: int = 3) -> Trajectory:
    rng = np.random.default_rng(seed)
    J = get_skeleton(skeleton).num_joints
    joints = np.cumsum(rng.normal(scale=5.0, size=(T, J, 3)), axis=0) + rng.normal(scale=300, size=(1, J, 3))
    return Trajectory(track_id, skeleton, np.arange(100, 100 + T), joints, rng.uniform(0.2, 1.0, size=(T, J)))


# --- skeletons -------------------------------------------------------------------------------------
def test_halpe26_and_wholebody23_map_by_name():
    halpe = get_skeleton("halpe26")
    points = np.arange(26 * 2, dtype=float).reshape(26, 2)
    coco, _ = convert(points, "halpe26", "coco17")
    np.testing.assert_array_equal(coco, points[:17])
    pan, _ = convert(points, "halpe26", "panoptic15")  # HALPE's own neck and mid-hip, not midpoints
    np.testing.assert_array_equal(pan[0], points[halpe.index("neck")])
    np.testing.assert_array_equal(pan[2], points[halpe.index("mid_hip")])
    assert [halpe.joints[i] for i in halpe.flip][20:22] == ["r_big_toe", "l_big_toe"]
    wb = get_skeleton("wholebody23")
    assert wb.joints[17:] == ("l_big_toe", "l_small_toe", "l_heel", "r_big_toe", "r_small_toe", "r_heel")
    feet, _ = convert(np.arange(23 * 2, dtype=float).reshape(23, 2), "wholebody23", "body25b")
    np.testing.assert_array_equal(feet[19:], np.arange(23 * 2, dtype=float).reshape(23, 2)[17:])


# --- trajectories ------------------------------------------------------------------------------------
def test_collect_trajectories_groups_by_id_with_gaps_and_confidence():
    j = np.arange(17 * 3, dtype=float).reshape(17, 3)
    person = lambda pid, k, **kw: {"id": pid, "score": 0.5, "skeleton": "coco17", "joints": (j + k).tolist(), **kw}  # noqa: E731
    docs = [{"frame": 5, "people": [person(1, 0), person(None, 9)]},
            {"frame": 6, "people": [person(1, 1, confidence=[0.25] * 17), person(2, 2)]},
            {"frame": 8, "people": [person(1, 3)]}]
    a, b = collect_trajectories(docs)
    assert (a.id, b.id) == (1, 2)
    assert a.frames.tolist() == [5, 6, 7, 8] and b.frames.tolist() == [6]
    np.testing.assert_array_equal(a.joints[3], j + 3)
    assert np.isnan(a.joints[2]).all() and (a.confidence[2] == 0).all()
    np.testing.assert_array_equal(a.confidence[:, 0], [0.5, 0.25, 0.0, 0.5])  # confidence, else the score
    with pytest.raises(ValueError, match="increasing frame numbers"):
        collect_trajectories(docs[::-1])
    with pytest.raises(ValueError, match="appears twice"):
        collect_trajectories([{"frame": 1, "people": [person(1, 0), person(1, 1)]}])


# --- smoothing ---------------------------------------------------------------------------------------
def test_butterworth_is_pose2sims_filtfilt_per_coordinate():
    t = random_track(T=60)
    out = butterworth(t, fps=30.0)  # order 4, 6 Hz: filtfilt of butter(2, 6 / 15)
    b, a = butter(2, 6.0 / 15.0, "low")
    np.testing.assert_allclose(out.joints, filtfilt(b, a, t.joints, axis=0, padlen=9), atol=1e-9)
    np.testing.assert_array_equal(out.confidence, t.confidence)
    with pytest.raises(ValueError, match="below half the frame rate"):
        butterworth(t, fps=10.0)
    with pytest.raises(ValueError, match="even number"):
        ButterworthConfig(order=3)


def test_butterworth_bridges_short_gaps_and_splits_at_long_ones():
    t = random_track(T=80)
    joints = t.joints.copy()
    joints[20:23, 0] = np.nan        # 3 frames: bridged
    joints[40:60, 1] = np.nan        # 20 frames > max_gap 10: split, stays missing
    joints[:5, 2] = np.nan           # before the first sample: not extrapolated
    t = replace(t, joints=joints, confidence=np.where(np.isfinite(joints[..., 0]), t.confidence, 0.0))
    out = butterworth(t, fps=30.0, config=ButterworthConfig(max_gap=10))
    assert np.isfinite(out.joints[20:23, 0]).all() and (out.confidence[20:23, 0] == 0).all()
    assert np.isnan(out.joints[40:60, 1]).all() and np.isfinite(out.joints[:40, 1]).all()
    assert np.isnan(out.joints[:5, 2]).all()
    b, a = butter(2, 6.0 / 15.0, "low")
    np.testing.assert_allclose(out.joints[60:, 1], filtfilt(b, a, joints[60:, 1], axis=0, padlen=9), atol=1e-9)
    assert segments(np.isfinite(joints[:, 1, 0]), 10) == [(0, 40), (60, 80)]
    short = replace(t, frames=t.frames[:6], joints=t.joints[:6], confidence=t.confidence[:6])
    np.testing.assert_array_equal(butterworth(short, 30.0).joints[:, 3:], short.joints[:, 3:])  # too short: as is


def test_smoothing_the_real_pose2sim_trial_lowers_its_jitter(capsys):
    raw = pose2sim_trajectory()
    smooth = butterworth(raw, fps=60.0)
    before, after = acceleration_mm(raw.joints), acceleration_mm(smooth.joints)
    with capsys.disabled():
        print(f"\nPose2Sim trial, frame-to-frame acceleration: raw {before:.2f} mm/frame^2, Butterworth 6 Hz "
              f"{after:.2f} ({after / before:.2f}x)")
    assert after < 0.5 * before
    # the filter removes jitter, not the motion: joints stay within a few cm of the raw ones
    assert np.nanmedian(np.linalg.norm(smooth.joints - raw.joints, axis=-1)) < 15.0


# --- markers and TRC -----------------------------------------------------------------------------
def test_marker_set_adds_neck_and_hip_to_coco17():
    t = random_track()
    m = marker_set(t)
    assert m.names[:3] == ("Nose", "LEye", "REye") and m.names[-2:] == ("Neck", "Hip")
    sk = get_skeleton("coco17")
    np.testing.assert_allclose(m.positions[:, -1], (t.joints[:, sk.index("l_hip")] + t.joints[:, sk.index("r_hip")]) / 2)
    np.testing.assert_allclose(m.confidence[:, -2], np.minimum(t.confidence[:, 5], t.confidence[:, 6]))
    np.testing.assert_array_equal(y_up_to_world(world_to_y_up(t.joints)), t.joints)


def test_trc_matches_pose2sims_layout_and_reads_back(tmp_path):
    t = random_track()
    t = replace(t, joints=np.where(np.arange(17)[None, :, None] == 4, np.nan, t.joints))  # REar never seen
    path = write_trc(tmp_path / "p.trc", t, fps=50.0)
    lines = path.read_text().splitlines()
    ours = [line.split("\t") for line in lines[:5]]
    theirs = [line.split("\t") for line in data_path(*POSE2SIM_TRC).read_text().splitlines()[:5]]
    assert ours[0][:3] == theirs[0][:3] and ours[1] == theirs[1]           # PathFileType 4, header names
    assert ours[2][4] == theirs[2][4] == "m" and ours[2][:3] == ["50", "50", "40"]
    assert ours[3][:2] == theirs[3][:2] == ["Frame#", "Time"] and ours[4][2:5] == theirs[4][2:5] == ["X1", "Y1", "Z1"]
    # an independent parse: numpy on the tab-separated rows (empty fields are NaN)
    table = np.genfromtxt(path, delimiter="\t", skip_header=5)
    np.testing.assert_array_equal(table[:, 0], np.arange(1, 41))
    np.testing.assert_allclose(table[:, 1], t.frames / 50.0, atol=1e-6)
    markers = marker_set(t)
    expected = world_to_y_up(markers.positions) / 1000.0
    np.testing.assert_allclose(table[:, 2:].reshape(40, -1, 3), expected, atol=1e-6)
    assert np.isnan(table[:, 2 + 3 * 4:2 + 3 * 5]).all()
    back = read_trc(path)
    assert back.names == markers.names and back.units == "m" and back.rate == 50.0
    np.testing.assert_allclose(back.positions, expected, atol=1e-6)


def test_trc_axes_are_pose2sims_the_real_trial_reprojects_onto_its_openpose_detections():
    """Pose2Sim's real TRC, brought into the calibration's world by our TRC axis convention,
    projects onto the real OpenPose detections of its subject (the person nearest in each view)."""
    rig = load_pose2sim_toml(data_path("pose2sim_balancing", "S00_Calibration", "Calib_qualisys.toml"))
    t = pose2sim_trajectory()
    errors = []
    for frame in (0, 50, 99):
        coco = t.joints[frame, :17]
        seen = np.all(np.isfinite(coco), axis=1)  # Pose2Sim has no eyes / ears
        for v, cam in enumerate(rig):
            folder = data_path(*TRIAL, "pose", f"cam0{v + 1}_json")
            people = read_openpose_json(folder / f"cam0{v + 1}.{frame:04d}.json", 25)
            kp, score = convert(people[..., :2], "body25b", "coco17", people[..., 2])
            uv, ok = np.full((17, 2), np.nan), np.zeros(17, dtype=bool)
            uv[seen], ok[seen] = cam.project(coco[seen])
            dist = np.nanmedian(np.where((score > 0.3) & ok, np.linalg.norm(kp - uv, axis=-1), np.nan), axis=1)
            errors.append(np.nanmin(dist))
    assert np.median(errors) < 25.0, errors  # pixels, on 1088x1920 images


# --- C3D ---------------------------------------------------------------------------------------------
def test_c3d_reads_back_with_ezc3d(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    a, b = random_track(0, T=30, track_id=3), random_track(1, T=20, track_id=7)
    b = replace(b, frames=b.frames + 15)  # frames 115..134, a is 100..129
    a = replace(a, joints=np.where((np.arange(30) == 4)[:, None, None], np.nan, a.joints))
    path = write_c3d(tmp_path / "p.c3d", [a, b], fps=60.0)
    c = ezc3d.c3d(str(path))
    labels = c["parameters"]["POINT"]["LABELS"]["value"]
    names = marker_set(a).names
    assert labels == [f"P3:{n}" for n in names] + [f"P7:{n}" for n in names]
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["mm"] and c["parameters"]["POINT"]["RATE"]["value"] == [60]
    assert c["parameters"]["SUBJECTS"]["NAMES"]["value"] == ["P3", "P7"]
    points = c["data"]["points"]  # (4, N, T)
    assert points.shape == (4, 2 * len(names), 35)
    M = len(names)
    np.testing.assert_allclose(points[:3, :M, :30].transpose(2, 1, 0), marker_set(a).positions, atol=1e-3)
    np.testing.assert_allclose(points[:3, M:, 15:].transpose(2, 1, 0), marker_set(b).positions, atol=1e-3)
    residuals = c["data"]["meta_points"]["residuals"][0]
    assert (residuals[:M, 4] == -1).all() and (residuals[M:, :15] == -1).all() and (residuals[:M, :4] == 0).all()
    analogs = c["data"]["analogs"][0]
    assert c["parameters"]["ANALOG"]["LABELS"]["value"][0] == "P3:Nose:confidence"
    np.testing.assert_allclose(analogs[:M, :30].T, marker_set(a).confidence, atol=1e-6)


# --- BVH ---------------------------------------------------------------------------------------------
def bvhio_positions(path, names):
    """Joint world positions (T, N, 3) by bvhio's own forward kinematics, in ``names`` order."""
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(path))
    layout = root.layout()
    index = {j.Name: k for k, (j, _, _) in enumerate(layout)}
    frames = len(root.Keyframes)
    out = np.zeros((frames, len(layout), 3))
    for f in range(frames):
        root.loadPose(f)
        out[f] = [list(j.PositionWorld) for j, _, _ in layout]
    return out[:, [index[n] for n in names]]


def test_bvh_of_the_real_pose2sim_trial_opens_in_bvhio_with_constant_bones(tmp_path):
    t = butterworth(pose2sim_trajectory(), fps=60.0)
    path = write_bvh(tmp_path / "trial.bvh", t, fps=60.0)
    skeleton, observed = bvh_skeleton(t)
    assert "LEye" not in skeleton.names and skeleton.names[0] == "Hip" and len(skeleton.names) == 22
    positions = bvhio_positions(path, skeleton.names)
    assert positions.shape == (100, 22, 3)
    text = path.read_text()
    assert "Frames: 100" in text and "Frame Time: 0.01666667" in text
    # bvhio's forward kinematics agrees with ours
    local, root = solve_rotations(skeleton, observed)
    np.testing.assert_allclose(positions, forward_kinematics(skeleton, local, root), atol=1e-5)
    # constant bone lengths, equal to the track's median bone lengths
    for i, p in enumerate(skeleton.parents):
        if p >= 0:
            lengths = np.linalg.norm(positions[:, i] - positions[:, p], axis=-1)
            assert np.ptp(lengths) < 1e-5, skeleton.names[i]
            median = np.nanmedian(np.linalg.norm(observed[:, i] - observed[:, p], axis=-1))
            assert abs(lengths[0] - median) < 1e-5
    # the root follows the hip; single-child bones point where the observed bones point
    np.testing.assert_allclose(positions[:, 0], observed[:, 0], atol=1e-5)
    for name in ("LKnee", "RAnkle", "LElbow", "RWrist"):  # bones whose parent has one child
        i = skeleton.names.index(name)
        p = skeleton.parents[i]
        a = positions[:, i] - positions[:, p]
        b = observed[:, i] - observed[:, p]
        cos = np.sum(a * b, axis=-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        assert cos.min() > 0.9999, name
    err = np.linalg.norm(positions - observed, axis=-1)
    assert np.median(err) < 0.05  # m: fixed bone lengths (and the multi-child joints' best fits) move the chains


def test_bvh_holds_missing_joints_and_refuses_a_track_without_a_rest_pose(tmp_path):
    t = random_track(T=10)
    joints = t.joints.copy()
    joints[3:5, 9] = np.nan  # the left wrist missing for two frames
    path = write_bvh(tmp_path / "a.bvh", replace(t, joints=joints), fps=30.0)
    assert path.exists()
    joints[:, 9] = np.where(np.arange(10)[:, None] % 2 == 0, np.nan, joints[:, 9])
    joints[:, 10] = np.where(np.arange(10)[:, None] % 2 == 1, np.nan, joints[:, 10])
    with pytest.raises(ValueError, match="no frame with all"):
        write_bvh(tmp_path / "b.bvh", replace(t, joints=joints), fps=30.0)
    assert not (tmp_path / "b.bvh").exists()


# --- CSV and export() -------------------------------------------------------------------------------
def test_csv_reads_back(tmp_path):
    a, b = random_track(0, T=5, track_id=1), random_track(1, T=3, track_id=0)
    a = replace(a, joints=np.where((np.arange(5) == 2)[:, None, None] & (np.arange(17) == 0)[None, :, None],
                                   np.nan, a.joints))
    path = write_csv(tmp_path / "p.csv", [a, b], fps=25.0)
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == 8
    assert [(r["frame"], r["track"]) for r in rows[:3]] == [("100", "0"), ("100", "1"), ("101", "0")]
    row = next(r for r in rows if r["frame"] == "102" and r["track"] == "1")
    assert row["Nose_x"] == "" and row["Nose_confidence"] == "0.0000"
    assert float(row["Hip_z"]) == pytest.approx(marker_set(a).positions[2, -1, 2], abs=0.01)
    assert float(row["time"]) == pytest.approx(102 / 25.0)


def test_export_smooths_by_default_and_names_files_per_subject(tmp_path):
    tracks = [random_track(0, T=40, track_id=0), random_track(1, T=40, track_id=5)]
    files = export("trc", tracks, tmp_path / "out" / "poses", fps=30.0)
    assert [f.name for f in files] == ["poses_P0.trc", "poses_P5.trc"]
    smoothed = world_to_y_up(marker_set(butterworth(tracks[0], 30.0)).positions) / 1000
    np.testing.assert_allclose(read_trc(files[0]).positions, smoothed, atol=1e-6)
    raw = export("trc", tracks[:1], tmp_path / "raw", fps=30.0, smooth=None)
    np.testing.assert_allclose(read_trc(raw[0]).positions, world_to_y_up(marker_set(tracks[0]).positions) / 1000,
                               atol=1e-6)
    assert [f.name for f in export("csv", tracks, tmp_path / "all", fps=30.0)] == ["all.csv"]
    assert set(FORMATS) == {"trc", "c3d", "bvh", "csv"}
    with pytest.raises(ValueError, match="expected one of"):
        export("fbx", tracks, tmp_path / "x", fps=30.0)
    with pytest.raises(ValueError, match="no tracked person"):
        export("c3d", [], tmp_path / "x", fps=30.0)


def test_the_python_example_of_exports_md_runs(tmp_path, monkeypatch):
    import re
    from pathlib import Path

    from fastervoxelpose.io.results import FrameResult, JsonlWriter, Person

    monkeypatch.chdir(tmp_path)
    track = random_track(T=30, track_id=0)
    Path("pose2sim").mkdir()
    with JsonlWriter("pose2sim/poses.jsonl") as writer:
        for f, j in zip(track.frames, track.joints):
            writer.write(FrameResult(int(f), [Person(0, 0.9, "coco17", j)]).to_json())
    doc = (Path(__file__).resolve().parents[2] / "docs" / "EXPORTS.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    exec(compile(block, "docs/EXPORTS.md", "exec"), {})
    assert sorted(p.name for p in Path("pose2sim").iterdir()) == [
        "poses.c3d", "poses.jsonl", "poses_P0.bvh", "poses_P0.trc"]


def test_refined_confidence_becomes_a_per_joint_value() -> None:
    """The refinement's [views, rms_px] per joint: 3+ views trusted fully, 2 views 2/3, the
    network's kept joint (0 views) 1/3, all times the person's score."""
    from fastervoxelpose.tracking.trajectories import collect_trajectories, joint_confidence

    refined = [[4, 3.2], [2, 9.0], [0, None]]
    np.testing.assert_allclose(joint_confidence(0.9, refined, 3), [0.9, 0.6, 0.3])
    np.testing.assert_allclose(joint_confidence(0.5, None, 2), [0.5, 0.5])
    frames = [{"frame": f, "people": [{"id": 0, "score": 0.9, "skeleton": "coco17",
                                       "joints": [[0.0, 0.0, float(f)]] * 3, "confidence": refined}]}
              for f in range(3)]
    (track,) = collect_trajectories(frames)
    np.testing.assert_allclose(track.confidence, [[0.9, 0.6, 0.3]] * 3)
