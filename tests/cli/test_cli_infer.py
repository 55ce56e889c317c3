"""End-to-end ``fastervoxelpose infer`` on the real files in ../shared/data: the Pose2Sim rig with
its real OpenPose BODY_25B folders, the Shelf calibration with the mmpose 2D prediction pickle;
JSONL content checked (frame numbers from file names, fields, skeleton, joints), and the same
output from every input format of the same evidence (OpenPose / COCO / pickle / heatmaps npz)."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import data_path, small_panoptic_checkpoint
from fastervoxelpose import VolumeBuilder
from fastervoxelpose.io.checkpoints import save_checkpoint
from fastervoxelpose.cli import main
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.io.results import JsonlWriter, read_jsonl
from fastervoxelpose.io.sources import FrameInput, match_folders, openpose_frames
from fastervoxelpose.evaluation.tracking import RootTracker
from fastervoxelpose.runtime.inference import run_inference
from fastervoxelpose.runtime.loading import adapt_model, load_model, rig_geometry
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.rigs.formats import load_rig

P2S = ("pose2sim_balancing",)
P2S_POSE = P2S + ("S00_P00_SingleParticipant", "S00_P00_T01_BalancingTrial", "pose")
P2S_TRC = P2S + ("S00_P00_SingleParticipant", "S00_P00_T01_BalancingTrial", "pose-3d",
                 "S00_P00_T01_BalancingTrial_0-100.trc")
P2S_CALIB = P2S + ("S00_Calibration", "Calib_qualisys.toml")
PERSON_KEYS = {"id", "score", "skeleton", "joints"}



@pytest.fixture(scope="module")
def model_path(tmp_path_factory) -> Path:
    """A small untrained Shelf-space COCO-17 model (16^3 cubes, 4 slots): fast, deterministic.
    With --min-score -1 every slot is reported, which exercises the whole output path."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "small.safetensors"
    save_checkpoint(FasterVoxelPose(ModelConfig.shelf(cube_voxels=16, max_people=4)), path)
    return path


def check_jsonl(path: Path, frames: list[int], joints: int = 17, skeleton: str = "coco17") -> list[dict]:
    text = path.read_text()
    assert text.endswith("\n")
    docs = read_jsonl(path)
    assert [d["frame"] for d in docs] == frames
    for d in docs:
        assert set(d) == {"frame", "people"} and isinstance(d["frame"], int)
        scores = [p["score"] for p in d["people"]]
        assert scores == sorted(scores, reverse=True)
        for p in d["people"]:
            assert set(p) == PERSON_KEYS
            assert p["skeleton"] == skeleton
            assert p["id"] is None or isinstance(p["id"], int)
            assert isinstance(p["score"], float)
            j = np.asarray(p["joints"], dtype=float)
            assert j.shape == (joints, 3) and np.isfinite(j).all()
    return docs


def test_infer_pose2sim_openpose_folders(tmp_path, model_path, capsys):
    out, npz = tmp_path / "poses.jsonl", tmp_path / "poses.npz"
    rc = main(["infer", "--rig", str(data_path(*P2S_CALIB)), "--keypoints", str(data_path(*P2S_POSE)),
               "--skeleton", "body25b", "--model", str(model_path), "--out", str(out), "--npz", str(npz),
               "--first", "40", "--max-frames", "3", "--min-score", "-1", "--refine", "none", "--no-progress",
               "--track-min-hits", "1"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "4 cameras ['cam_01', 'cam_02', 'cam_03', 'cam_04']" in text and "frames/s" in text
    docs = check_jsonl(out, [40, 41, 42])  # cam01.0040.json -> 40
    assert all(len(d["people"]) == 4 for d in docs)  # min-score -1: every slot
    assert [p["id"] for p in docs[0]["people"]] == [0, 1, 2, 3]
    z = np.load(npz)
    assert z["frames"].tolist() == [40, 41, 42]
    np.testing.assert_allclose(z["poses"][1, 0], docs[1]["people"][0]["joints"], atol=0.06)


def test_threads_are_one_budget_for_the_networks_and_the_rust_core(tmp_path, model_path, monkeypatch):
    import fastervoxelpose
    import fastervoxelpose.cli.infer as infer_command

    kept = []  # infer keeps freed memory mapped for the next frame (core/allocator.py)
    monkeypatch.setattr(infer_command, "keep_freed_memory", lambda: kept.append(True) or True)
    torch_threads = torch.get_num_threads()
    try:
        with fastervoxelpose.num_threads(2):  # restores the core's setting after
            assert main(["infer", "--rig", str(data_path(*P2S_CALIB)), "--keypoints", str(data_path(*P2S_POSE)),
                         "--skeleton", "body25b", "--model", str(model_path), "--out", str(tmp_path / "p.jsonl"),
                         "--max-frames", "1", "--no-progress", "--threads", "1"]) == 0
            assert (torch.get_num_threads(), fastervoxelpose.get_num_threads()) == (1, 1)
            assert kept == [True]
    finally:
        torch.set_num_threads(torch_threads)


def trc_hips_world(frame: int) -> np.ndarray:
    """Pose2Sim's own triangulation (a method output, not ground truth) of the mid-hip, in our
    world: TRC axes (X, Y up, Z) in metres are (y, z, x) of the calibration frame."""
    lines = data_path(*P2S_TRC).read_text().splitlines()
    row = np.array(lines[6 + frame].split("\t"), dtype=float)
    rhip, lhip = row[2:5], row[20:23]
    mid = (rhip + lhip) / 2
    return 1000.0 * np.array([mid[2], mid[0], mid[1]])


def test_openpose_evidence_lands_where_pose2sim_triangulated(model_path):
    """The OpenPose BODY_25B detections of the 4 real views, mapped to COCO-17 and rendered in
    the letterboxed portrait geometry, meet in the volume at the person Pose2Sim triangulated."""
    rig = load_rig(data_path(*P2S_CALIB))
    model, _ = load_model(str(model_path))
    geometry = rig_geometry(model, rig)
    adapt_model(model, geometry)
    assert geometry.image_size == (1088, 1920)
    _, frames = openpose_frames(data_path(*P2S_POSE), rig, model, "body25b", geometry=geometry, first=0, limit=60)
    builder = VolumeBuilder(rig, model.config.space, geometry)
    for item in frames:
        if item.frame not in (0, 59):
            continue
        bev = builder.bev(item.heatmaps)
        hips = bev[11] + bev[12]
        ix, iy = np.unravel_index(np.argmax(hips), hips.shape)
        peak = model.config.space.index_to_world(np.array([[ix, iy, 0]]))[0]
        truth = trc_hips_world(item.frame)
        assert np.linalg.norm(peak[:2] - truth[:2]) < 200.0, (item.frame, peak, truth)


def test_folders_in_rig_order_and_frame_numbers_from_names(tmp_path, model_path):
    """Folders not named after the cameras are taken in sorted (rig) order; OpenPose's
    ``video_000000000300_keypoints.json`` names give frame 300."""
    src = data_path(*P2S_POSE)
    for v, cam in enumerate(["a_view", "b_view", "c_view", "d_view"]):
        (tmp_path / "kp" / cam).mkdir(parents=True)
        for i in (10, 11):
            shutil.copy(src / f"cam0{v + 1}_json" / f"cam0{v + 1}.{i:04d}.json",
                        tmp_path / "kp" / cam / f"video_{290 + i:012d}_keypoints.json")
    rig = load_rig(data_path(*P2S_CALIB))
    assert [p.name for p in match_folders(tmp_path / "kp", rig)] == ["a_view", "b_view", "c_view", "d_view"]
    assert [p.name for p in match_folders(src, rig)] == ["cam01_json", "cam02_json", "cam03_json", "cam04_json"]
    out = tmp_path / "p.jsonl"
    assert main(["infer", "--rig", str(data_path(*P2S_CALIB)), "--keypoints", str(tmp_path / "kp"),
                 "--skeleton", "body25b", "--model", str(model_path), "--out", str(out), "--no-progress"]) == 0
    check_jsonl(out, [300, 301])


def test_same_evidence_same_poses_across_formats(tmp_path, model_path):
    """The Shelf calibration (VoxelPose JSON) and the mmpose 2D prediction pickle: the pickle, the
    same detections as COCO JSON, and their rendered heatmaps as npz give identical JSONL."""
    calib = data_path("shelf", "calibration_shelf.json")
    pkl = data_path("shelf", "mmpose_subset", "pred_shelf_maskrcnn_hrnet_coco.pkl")
    common = ["--rig", str(calib), "--image-size", "1032", "776", "--model", str(model_path), "--min-score", "-1", "--refine", "none",
              "--keypoint-min-score", "0", "--no-progress"]
    assert main(["infer", "--predictions", str(pkl), "--out", str(tmp_path / "pkl.jsonl"), *common]) == 0
    with open(pkl, "rb") as f:
        doc = pickle.load(f)
    images, anns = [], []
    for key, people in doc.items():
        cam, frame = (int(v) for v in key.split("_"))
        images.append({"id": len(images), "file_name": f"{cam}/{frame:06d}.jpg"})
        for p in people:
            k = np.asarray(p["pred"], dtype=float)
            anns.append({"image_id": images[-1]["id"], "keypoints": k.ravel().tolist(), "score": 1.0})
    coco = tmp_path / "dets.json"
    coco.write_text(json.dumps({"images": images, "annotations": anns}))
    # COCO ground-truth semantics make every visible joint score 1, the pickle keeps its scores:
    # compare at amplitude 1 (the default: Gaussians drawn at 1, scores only gate)
    assert main(["infer", "--coco", str(coco), "--skeleton", "coco17", "--out", str(tmp_path / "coco.jsonl"),
                 *common]) == 0
    a, b = read_jsonl(tmp_path / "pkl.jsonl"), read_jsonl(tmp_path / "coco.jsonl")
    frames = sorted({int(k.split("_")[1]) for k in doc})
    check_jsonl(tmp_path / "pkl.jsonl", frames)
    assert a == b

    # the same heatmaps as npz (F, V, J, H, W) + geometry
    rig = load_rig(calib, image_size=(1032, 776))
    model, _ = load_model(str(model_path))
    from fastervoxelpose.io.sources import voxelpose_frames
    _, items = voxelpose_frames(pkl, rig, model, geometry=rig_geometry(model, rig))
    hm = np.stack([it.heatmaps.transpose(0, 3, 1, 2) for it in items])
    g = model.config.heatmap_geometry
    np.savez(tmp_path / "hm.npz", heatmaps=hm, image_size=np.array(g.image_size), image_to_heatmap=g.image_to_heatmap,
             frames=np.array(frames))
    assert main(["infer", "--heatmaps", str(tmp_path / "hm.npz"), "--out", str(tmp_path / "npz.jsonl"),
                 *common]) == 0
    assert read_jsonl(tmp_path / "npz.jsonl") == a


def test_jsonl_lines_are_whole_after_a_crash(tmp_path, model_path):
    rig = load_rig(data_path(*P2S_CALIB))
    model, _ = load_model(str(model_path))
    geometry = rig_geometry(model, rig)
    adapt_model(model, geometry, min_score=-1)
    _, frames = openpose_frames(data_path(*P2S_POSE), rig, model, "body25b", geometry=geometry, limit=2)

    def crashing():
        yield from frames
        raise RuntimeError("camera unplugged")

    path = tmp_path / "p.jsonl"
    seen = []
    with pytest.raises(RuntimeError):
        with JsonlWriter(path) as w:
            def on(result, item):
                w.write(result.to_json())
                seen.append(path.read_text())  # flushed: a reader sees whole lines at once
            run_inference(model, rig, crashing(), on)
    assert [s.count("\n") for s in seen] == [1, 2] and all(s.endswith("\n") for s in seen)
    check_jsonl(path, [0, 1])


def test_tracker_keeps_ids():
    t = RootTracker(500)
    assert t.assign(np.array([[0, 0, 900], [2000, 0, 900]])) == [0, 1]
    assert t.assign(np.array([[2100, 50, 900], [100, 0, 900], [5000, 0, 900]])) == [1, 0, 2]


def test_clear_errors(tmp_path, model_path, capsys):
    rig = str(data_path(*P2S_CALIB))
    assert main(["infer", "--rig", rig, "--keypoints", str(tmp_path), "--model", str(model_path),
                 "--out", str(tmp_path / "x.jsonl")]) == 2
    assert "--keypoints" in capsys.readouterr().err
    assert main(["infer", "--rig", rig, "--keypoints", str(data_path(*P2S_POSE)), "--model", "nope",
                 "--out", str(tmp_path / "x.jsonl")]) == 2
    assert "--model" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    np.savez(bad, heatmaps=np.zeros((1, 4, 17, 8, 8), np.float32))
    assert main(["infer", "--rig", rig, "--heatmaps", str(bad), "--model", str(model_path),
                 "--out", str(tmp_path / "x.jsonl")]) == 2
    assert "image_size" in capsys.readouterr().err


def test_frame_input_dataclass():
    f = FrameInput(3, np.zeros((1, 2, 2, 1), np.float32))
    assert f.detections is None


def test_yaml_config_and_command_line_override(tmp_path, model_path, capsys):
    cfg = tmp_path / "infer.yaml"
    cfg.write_text(f"rig: {data_path(*P2S_CALIB)}\nkeypoints: {data_path(*P2S_POSE)}\nskeleton: body25b\n"
                   f"model: {model_path}\nout: {tmp_path / 'a.jsonl'}\nmax-frames: 2\nfirst: 7\nno_progress: true\n"
                   "space-center: [0, 0, 900]\n")
    assert main(["infer", "--config", str(cfg)]) == 0
    assert "at (0.0, 0.0, 900.0)" in capsys.readouterr().out
    check_jsonl(tmp_path / "a.jsonl", [7, 8])
    assert main(["infer", "--config", str(cfg), "--out", str(tmp_path / "b.jsonl"), "--first", "20"]) == 0
    check_jsonl(tmp_path / "b.jsonl", [20, 21])
    (tmp_path / "bad.yaml").write_text("rig: x\nwidth: 3\n")
    assert main(["infer", "--config", str(tmp_path / "bad.yaml")]) == 2
    assert "unknown option 'width'" in capsys.readouterr().err
    assert main(["infer", "--rig", "x.toml", "--out", "o.jsonl"]) == 2
    assert "give exactly one" in capsys.readouterr().err


def test_rerun_flag_without_rerun_installed(tmp_path, model_path, caplog):
    pytest.importorskip("matplotlib")
    import importlib.util
    if importlib.util.find_spec("rerun") is not None:
        pytest.skip("rerun-sdk is installed: --rerun would spawn a viewer")
    out = tmp_path / "p.jsonl"
    assert main(["infer", "--rig", str(data_path(*P2S_CALIB)), "--keypoints", str(data_path(*P2S_POSE)),
                 "--skeleton", "body25b", "--model", str(model_path), "--out", str(out), "--max-frames", "2",
                 "--min-score", "-1", "--refine", "none", "--rerun", "--pictures", str(tmp_path / "pics"),
                 "--no-progress"]) == 0
    check_jsonl(out, [0, 1])
    assert sorted(p.name for p in (tmp_path / "pics").iterdir()) == [
        "frame_000000_3d.png", "frame_000000_bev.png", "frame_000000_planes.png", "frame_000000_views.png"]


def test_infer_on_real_panoptic_images_through_the_backbone(tmp_path, capsys):
    """--images: the real Panoptic HD frames (one folder per camera, named after the cameras),
    through the PoseResNet-50 (random weights) at 4 x the model's heatmap size."""
    root = data_path("panoptic", "hd_frames_160422")
    model = small_panoptic_checkpoint(tmp_path / "pan.safetensors")
    out = tmp_path / "p.jsonl"
    assert main(["infer", "--rig", str(root / "camera_parameters.json"), "--rig-cameras", "00_03", "00_06", "00_12",
                 "00_13", "00_23", "--images", str(root), "--model", str(model), "--out", str(out),
                 "--max-frames", "1", "--min-score", "-1", "--refine", "none", "--no-progress"]) == 0
    assert "heatmaps (120, 64)" in capsys.readouterr().out
    docs = check_jsonl(out, [4500], joints=15, skeleton="panoptic15")  # 00_03_00004500.jpg -> 4500
    assert len(docs[0]["people"]) == 2
