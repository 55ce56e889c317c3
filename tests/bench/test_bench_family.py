"""``bench family``: heatmaps to poses for the CPU-sized family, the reference width and the
reference method, in one interleaved run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fastervoxelpose.bench.common import nearest_poses, standing_people
from fastervoxelpose.bench.cpu_family import family_benchmark, format_family
from fastervoxelpose.io.checkpoints import narrowed_state_dict, save_checkpoint
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.runtime.zoo import load_model


def test_standing_people_are_a_metre_apart_and_upright():
    people = standing_people(10, np.random.default_rng(0))
    assert people.shape == (10, 17, 3)
    roots = people[:, 11:13].mean(1)
    gaps = np.linalg.norm(roots[:, None, :2] - roots[None, :, :2], axis=-1) + np.eye(10) * 1e9
    assert gaps.min() > 900 and np.allclose(people[:, 15:, 2], 80)


def test_nearest_poses_pairs_each_pose_with_the_closest_by_mean_joint_distance():
    people = standing_people(3, np.random.default_rng(1))
    found = people[[2, 0]] + np.array([0.0, 0.0, 30.0])  # two of them, 30 mm higher, in another order
    errors, index = nearest_poses(people, found)
    assert index[0] == 1 and index[2] == 0
    assert np.allclose(errors[[0, 2]], 30.0) and errors[1] > 900


def test_family_report_times_every_runner_and_checks_the_fast_path(tmp_path, monkeypatch):
    monkeypatch.setenv("FASTERVOXELPOSE_CACHE", str(tmp_path / "cache"))
    wide = load_model("universal")
    narrow = FasterVoxelPose(dataclasses.replace(wide.config, detector_width=16, joint_width=16, weight_width=16))
    narrow.load_state_dict(narrowed_state_dict(wide.state_dict(), narrow.state_dict()))
    save_checkpoint(narrow, tmp_path / "narrow.safetensors")
    report = family_benchmark(str(tmp_path / "narrow.safetensors"), "universal", people=(1, 2), repeats=1)
    assert [r["people"] for r in report["rows"]] == [1, 2] and report["backend"] in ("onnx", "torch")
    for row in report["rows"]:
        runners = [k for k, v in row.items() if isinstance(v, dict)]
        assert len(runners) == 5 and all(row[k]["ms"] > 0 for k in runners)
        assert row["family_fast_vs_slow_mm"] < 1.0  # the chosen backend gives the slow path's poses
        # the reference method runs on the true people: it finds every one of them
        reference = row["reference method (64^3, torch geometry, fp32)"]
        assert reference["true_people_found"] == row["people"] and reference["mpjpe_mm"] < 200
        default = next(v for k, v in row.items() if isinstance(v, dict) and "default output" in k)
        assert default["people_found"] <= row[runners[2]]["people_found"]  # the gate and verification only drop
    table = format_family(report)
    assert "| reference method (64^3, torch geometry, fp32) |" in table and "1 person:" in table
    assert "people out (true found), MPJPE" in table
    with pytest.raises(ValueError, match="another space"):
        space = dataclasses.replace(narrow.config.space, center_mm=(0.0, 0.0, 900.0))
        other = FasterVoxelPose(dataclasses.replace(narrow.config, space=space))
        save_checkpoint(other, tmp_path / "other.safetensors")
        family_benchmark(str(tmp_path / "other.safetensors"), "universal", people=(1,), repeats=1)
