"""``infer --export/--smooth`` on the real Pose2Sim trial (real OpenPose BODY_25B detections, the
shipped universal model): BVH per track that bvhio opens with constant bones, TRC, C3D; errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fastervoxelpose.cli import main
from fastervoxelpose.exports import read_trc

from conftest import data_path
from test_exports import bvhio_positions

CALIB = ("pose2sim_balancing", "S00_Calibration", "Calib_qualisys.toml")
POSE = ("pose2sim_balancing", "S00_P00_SingleParticipant", "S00_P00_T01_BalancingTrial", "pose")


def infer(tmp_path, *extra: str) -> int:
    return main(["infer", "--rig", str(data_path(*CALIB)), "--keypoints", str(data_path(*POSE)), "--skeleton",
                 "body25b", "--model", "universal", "--max-frames", "12", "--track-min-hits", "1", "--no-progress",
                 "--out", str(tmp_path / "poses.jsonl"), *extra])


def test_infer_exports_the_real_pose2sim_trial_per_track(tmp_path, capsys):
    pytest.importorskip("bvhio")
    pytest.importorskip("ezc3d")
    assert infer(tmp_path, "--fps", "60", "--smooth", "--export", "bvh", "trc", "c3d",
                 "--export-stem", str(tmp_path / "out" / "trial"), "--export-min-frames", "10") == 0
    printed = capsys.readouterr().out
    bvh = sorted((tmp_path / "out").glob("trial_P*.bvh"))
    trc = sorted((tmp_path / "out").glob("trial_P*.trc"))
    # the participant alone: the refinement drops the network's ghosts, and the bystander stands
    # outside this (default) capture space
    assert len(bvh) == 1 and [p.stem for p in bvh] == [p.stem for p in trc]
    assert (tmp_path / "out" / "trial.c3d").exists() and "trial_P0.bvh" in printed
    for path in bvh:
        text = path.read_text()
        names = [line.split()[-1] for line in text.splitlines() if line.strip().startswith(("ROOT", "JOINT"))]
        positions = bvhio_positions(path, names)
        assert positions.shape[0] >= 10 and names[0] == "Hip"
        parents = {}
        depth: list[str] = []
        for line in text.split("MOTION")[0].splitlines():  # the hierarchy's parents from the nesting
            word = line.strip().split(" ")[0]
            if word in ("ROOT", "JOINT"):
                name = line.split()[-1]
                parents[name] = depth[-1] if depth else None
                pending = name
            elif word == "{":
                depth.append(pending if pending else "")
                pending = ""
            elif word == "}":
                depth.pop()
            elif word == "End":
                pending = ""
        for child, parent in parents.items():
            if parent:
                i, p = names.index(child), names.index(parent)
                lengths = np.linalg.norm(positions[:, i] - positions[:, p], axis=-1)
                assert 0.01 < lengths[0] < 0.8 and np.ptp(lengths) < 1e-5, (path.name, child)
    data = read_trc(trc[0])
    assert data.units == "m" and data.rate == 60 and "RHip" in data.names and "Neck" in data.names
    # --smooth: the streamed JSONL is One-Euro filtered (differs from the raw after the first frame)
    smoothed = [json.loads(line) for line in (tmp_path / "poses.jsonl").read_text().splitlines()]
    assert infer(tmp_path / "raw") == 0
    raw = [json.loads(line) for line in (tmp_path / "raw" / "poses.jsonl").read_text().splitlines()]
    first = lambda docs, f: next(np.array(p["joints"]) for p in docs[f]["people"] if p["id"] == 0)  # noqa: E731
    np.testing.assert_allclose(first(smoothed, 0), first(raw, 0), atol=0.11)
    assert np.abs(first(smoothed, 5) - first(raw, 5)).max() > 1.0


def test_infer_export_options_are_checked_before_the_frames_run(tmp_path, capsys):
    for extra, message in ((["--export", "trc"], "--export: needs the frame rate: give --fps"),
                           (["--fps", "60", "--overlay", str(tmp_path / "o")], "--overlay: draws over the input videos"),
                           (["--fps", "60", "--export", "trc", "--cutoff", "40"],
                            "--cutoff: 40.0 Hz must be below half the frame rate (60 fps)")):
        assert infer(tmp_path, *extra) != 0
        assert message in capsys.readouterr().err
        assert not (tmp_path / "poses.jsonl").exists()
    with pytest.raises(SystemExit):
        infer(tmp_path, "--fps", "60", "--export", "fbx")


def test_rrd_needs_rerun_sdk_and_rerun_without_it_only_warns(tmp_path, monkeypatch, capsys, caplog):
    import sys

    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    assert infer(tmp_path, "--rrd", str(tmp_path / "p.rrd")) != 0
    assert "--rrd: needs rerun-sdk, which is not installed" in capsys.readouterr().err
    assert infer(tmp_path, "--rerun", "--max-frames", "1") == 0
    assert "--rerun: needs rerun-sdk" in caplog.text and (tmp_path / "poses.jsonl").exists()
