"""Videos in: synchronised cameras, the rtmlib detector wired through a made-up ONNX model, and
``infer --videos`` on the real Panoptic HD frames to exports, an overlay mp4 and a Rerun recording."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from fastervoxelpose import CameraRig
from fastervoxelpose.cli import main
from fastervoxelpose.video.made_up import write_memory_detector, write_memory_rtmpose
from fastervoxelpose.video.reader import open_cameras

from conftest import PANOPTIC_HD5, data_path, random_rig

ROOT = Path(__file__).resolve().parents[2]


def small_rig(names, size=(64, 48)) -> CameraRig:
    rig = random_rig(np.random.default_rng(0), len(names), np.zeros(3), image_size=size)
    return CameraRig(tuple(replace(c, name=n) for c, n in zip(rig, names)))


def write_video(path: Path, frames: int, level0: int, size=(64, 48), fps=25.0) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), fps, size)
    for k in range(frames):
        writer.write(np.full((size[1], size[0], 3), level0 + 20 * k, np.uint8))
    writer.release()


def level(image: np.ndarray) -> int:
    return int(round(float(image.mean())))


def test_videos_are_matched_by_name_and_read_in_sync_with_offsets(tmp_path):
    write_video(tmp_path / "Cam_01.mp4", 8, 10)
    write_video(tmp_path / "cam2.mp4", 10, 15)
    (tmp_path / "notes.txt").write_text("not a camera")
    rig = small_rig(["cam1", "cam_2"])
    cams = open_cameras(tmp_path, rig, offsets=[0, 2])
    assert [s.path.name for s in cams.sources] == ["Cam_01.mp4", "cam2.mp4"] and cams.fps == pytest.approx(25.0)
    assert len(cams) == 8  # camera 2 from its frame 2: 8 left, camera 1 has 8
    got = [(f, [level(im) for im in images]) for f, images in cams]
    for f, (a, b) in got:
        assert abs(a - (10 + 20 * f)) <= 7 and abs(b - (15 + 20 * (f + 2))) <= 7, (f, a, b)  # levels 20 apart
    # a window of the frames (a forward skip is decoded, not seeked)
    assert [f for f, _ in cams.read([3, 5])] == [3, 5]
    with pytest.raises(ValueError, match="offset|frame indices"):
        open_cameras(tmp_path, rig, offsets=[0, -1])
    with pytest.raises(ValueError, match="one per camera"):
        open_cameras(tmp_path, rig, offsets=[0])
    with pytest.raises(ValueError, match="is 64x48, camera cam1 of the rig 32x24"):
        open_cameras(tmp_path, small_rig(["cam1", "cam_2"], size=(32, 24)))
    with pytest.raises(ValueError, match="2 videos/image folders .* for 3 cameras"):
        open_cameras(tmp_path, small_rig(["a", "b", "c"]))


def test_image_folders_are_sequences_in_frame_number_order(tmp_path):
    for cam, numbers in (("c1", (4500, 5514, 6859)), ("c2", (7, 8, 9, 10))):
        (tmp_path / cam).mkdir()
        for k, n in enumerate(numbers):
            cv2.imwrite(str(tmp_path / cam / f"{cam}_{n:08d}.png"), np.full((48, 64, 3), 30 * k + 5, np.uint8))
    cams = open_cameras(tmp_path, small_rig(["c1", "c2"]), offsets=[0, 1])
    assert cams.kind == "images" and cams.fps is None and len(cams) == 3
    assert [(f, [level(i) for i in ims]) for f, ims in cams] == [(0, [5, 35]), (1, [35, 65]), (2, [65, 95])]


def test_the_made_up_detectors_run_through_rtmlibs_own_rtmo_and_rtmpose_code(tmp_path):
    pytest.importorskip("rtmlib")
    from fastervoxelpose.video.detector import PoseDetector

    rng = np.random.default_rng(0)
    images = [cv2.resize(rng.integers(0, 255, (9, 16, 3), dtype=np.uint8), (1920, 1080),
                         interpolation=cv2.INTER_NEAREST) for _ in range(4)]
    people = []
    for _ in images:  # two people apart (rtmlib's NMS merges overlapping boxes)
        people.append(np.stack([np.c_[rng.uniform(100, 700, 26), rng.uniform(100, 1000, 26), rng.uniform(0.3, 1, 26)],
                                np.c_[rng.uniform(1100, 1800, 26), rng.uniform(100, 1000, 26),
                                      rng.uniform(0.3, 1, 26)]]))
    model = write_memory_detector(tmp_path / "halpe.onnx", images, people)
    detector = PoseDetector("rtmo", model=model)
    assert detector.skeleton == "halpe26"
    for i in (2, 0):
        jpeg = cv2.imdecode(cv2.imencode(".jpg", images[i], [cv2.IMWRITE_JPEG_QUALITY, 70])[1], cv2.IMREAD_COLOR)
        got = detector(jpeg)
        got = got[np.argsort(got[:, 0, 0])]
        np.testing.assert_allclose(got, people[i], atol=1e-3)  # through rtmlib's letterbox scale and back
    # rtmlib's two stages: YOLOX person boxes, then RTMPose's SimCC per box (half-pixel bins in the crop)
    pose, person = write_memory_rtmpose(tmp_path / "rtmpose.onnx", tmp_path / "yolox.onnx", images, people)
    detector = PoseDetector("rtmpose", model=pose, person_model=person)
    assert detector.skeleton == "halpe26"
    got = detector(images[1])
    got = got[np.argsort(got[:, 0, 0])]
    np.testing.assert_allclose(got[..., :2], people[1][..., :2], atol=1.5)
    np.testing.assert_allclose(got[..., 2], people[1][..., 2], atol=1e-6)
    wholebody = [np.c_[rng.uniform(100, 900, (1, 133, 2)), np.full((1, 133, 1), 0.8)] for _ in images]
    detector = PoseDetector(model=write_memory_detector(tmp_path / "wb.onnx", images, wholebody))
    assert detector.skeleton == "wholebody23" and detector(images[1]).shape == (1, 23, 3)
    with pytest.raises(FileNotFoundError, match="--detector-model: .* is not a file"):
        PoseDetector(model=tmp_path / "missing.onnx")
    with pytest.raises(ValueError, match="--person-model: only used with --detector rtmpose"):
        PoseDetector(model=model, person_model=model)
    with pytest.raises(ValueError, match="gives 5 keypoints"):
        PoseDetector(model=write_memory_detector(tmp_path / "k5.onnx", images[:1], [np.ones((1, 5, 3))]))


def made_up_example():
    """examples/made_up_detector.py as a module."""
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import made_up_detector
    finally:
        sys.path.pop(0)
    return made_up_detector


@pytest.fixture(scope="module")
def panoptic_detector(tmp_path_factory) -> Path:
    """The docs' made-up detector: the real Panoptic HD frames, memorising the projections of the
    three real people of Panoptic 160906_band1 frame 168 (examples/made_up_detector.py)."""
    pytest.importorskip("rtmlib")
    data_path("panoptic", "hd_frames_160422")
    data_path("panoptic", "160906_band1")
    out = tmp_path_factory.mktemp("detector") / "made_up_rtmo.onnx"
    made_up_example().main(str(out))
    return out


def test_infer_videos_on_real_panoptic_frames_to_exports_overlay_and_rerun(tmp_path, panoptic_detector, capsys):
    """Images -> (made-up) RTMO through rtmlib -> heatmaps -> the universal model -> tracks ->
    TRC, C3D, BVH, CSV, an overlay mp4 per camera and an .rrd, each read back."""
    root = data_path("panoptic", "hd_frames_160422")
    out = tmp_path / "poses.jsonl"
    assert main(["infer", "--rig", str(root / "camera_parameters.json"), "--rig-cameras", *PANOPTIC_HD5,
                 "--videos", str(root), "--detector-model", str(panoptic_detector), "--model", "universal",
                 "--space-center", "0", "-500", "800", "--fps", "30", "--track-min-hits", "1", "--max-frames", "3",
                 "--out", str(out), "--export", "trc", "c3d", "bvh", "csv", "--overlay", str(tmp_path / "overlay"),
                 "--rrd", str(tmp_path / "poses.rrd"), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "videos: 5 synchronised frames" in text and "detector rtmo" in text
    docs = [json.loads(line) for line in out.read_text().splitlines()]
    assert [d["frame"] for d in docs] == [0, 1, 2]
    # the three real people, found where their ground truth stands
    joints, _ = made_up_example().people_3d()
    gt_roots = np.nanmean(joints[:, [11, 12]], axis=1)
    for d in docs:
        roots = np.array([np.mean(np.array(p["joints"])[[11, 12]], axis=0) for p in d["people"]])
        assert len(roots) == 3 and sorted(p["id"] for p in d["people"]) == [0, 1, 2]
        dist = np.linalg.norm(roots[:, None] - gt_roots[None], axis=-1).min(axis=0)
        assert dist.max() < 150.0, dist  # mm
    # exports: one subject per track
    names = sorted(p.name for p in tmp_path.iterdir())
    for f in ("poses.c3d", "poses.csv", "poses_P0.bvh", "poses_P2.bvh", "poses_P1.trc", "poses.rrd"):
        assert f in names, names
    ezc3d = pytest.importorskip("ezc3d")
    c3d = ezc3d.c3d(str(tmp_path / "poses.c3d"))
    assert c3d["parameters"]["SUBJECTS"]["NAMES"]["value"] == ["P0", "P1", "P2"]
    assert c3d["data"]["points"].shape[2] == 3
    # the overlay: 3 frames per camera at half size, the tracks' colours drawn at their joints
    from fastervoxelpose.rigs.formats import load_panoptic
    from fastervoxelpose.video.overlay import track_colour
    rig = load_panoptic(root / "camera_parameters.json", PANOPTIC_HD5)
    cap = cv2.VideoCapture(str(tmp_path / "overlay" / "00_06.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3 and cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    ok, image = cap.read()
    cap.release()
    assert ok and image.shape == (540, 960, 3)
    for person in docs[0]["people"]:
        uv, seen = rig[1].project(np.array(person["joints"]))
        r, g, b = track_colour(person["id"])
        wrist = np.array(uv[9] / 2, int)  # l_wrist, on a limb
        patch = image[wrist[1] - 3:wrist[1] + 4, wrist[0] - 3:wrist[0] + 4].reshape(-1, 3).astype(int)
        assert seen[9] and np.min(np.abs(patch - [b, g, r]).sum(axis=1)) < 90, (person["id"], patch.mean(0))
    # the Rerun recording: cameras with images, and the people by track id
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader
    entities: dict[str, list] = {}
    for chunk in RrdReader(str(tmp_path / "poses.rrd")).stream():
        entities.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    for cam in PANOPTIC_HD5:
        assert f"/world/cameras/{cam}" in entities and f"/world/cameras/{cam}/image" in entities
    for pid in (0, 1, 2):
        batches = [b for b in entities[f"/world/people/{pid}"] if "Points3D:positions" in b.schema.names]
        frames = [f for b in batches for f in b.column("frame").to_pylist()]
        points = [p for b in batches for p in b.column("Points3D:positions").to_pylist()]
        assert frames == [0, 1, 2]
        person = next(p for p in docs[0]["people"] if p["id"] == pid)
        np.testing.assert_allclose(np.array(points[0]), np.array(person["joints"]), atol=0.1)


def test_rerun_viewer_path_logs_people_by_track_id(tmp_path, monkeypatch):
    """``--rerun`` / ``frame_pictures(rerun=True)``: the spawned viewer gets the people by track id
    (the viewer replaced by a file sink here)."""
    rr = pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from fastervoxelpose.video import pictures as viz
    from fastervoxelpose.io.results import Person

    monkeypatch.setattr(rr.RecordingStream, "spawn", lambda self, *a, **k: self.save(str(tmp_path / "viewer.rrd")))
    monkeypatch.setattr(viz, "_RECORDING", None)
    rig = small_rig(["a", "b"])
    rng = np.random.default_rng(0)
    pose = lambda: rng.normal(size=(17, 3)) * 300  # noqa: E731
    assert viz.log_rerun(rig, 7, [Person(4, 0.9, "coco17", pose()), Person(None, 0.2, "coco17", pose())], "coco17")
    assert viz.log_rerun(rig, 8, [Person(4, 0.9, "coco17", pose())], "coco17")
    viz._RECORDING.close()
    seen: dict[str, list] = {}
    for chunk in RrdReader(str(tmp_path / "viewer.rrd")).stream():
        batch = chunk.to_record_batch()
        if "frame" in batch.schema.names:
            seen.setdefault(chunk.entity_path, []).extend(batch.column("frame").to_pylist())
    assert seen["/world/people/4"] == [7, 8] and 7 in seen["/world/people/tentative"]
    assert 8 in seen["/world/people/tentative"]  # cleared in frame 8, when no tentative person is seen
