"""Every Python script in scripts/ starts (its ``--help``): a moved module or a renamed function
breaks a script the docs tell people to run, and nothing else imports them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fastervoxelpose.cli import main

SCRIPTS = sorted((Path(__file__).resolve().parents[2] / "scripts").glob("*.py"))


def test_the_scripts_folder_has_python_scripts() -> None:
    assert len(SCRIPTS) >= 3, SCRIPTS


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_starts(script: Path) -> None:
    done = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "usage:" in done.stdout


def test_choose_min_score_refuses_a_rig_model_on_another_rig() -> None:
    """A rig model measured on another rig's scenes would silently be measured on its own (the
    script pointed only a model named 'universal' at other rigs)."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, str(root / "scripts" / "choose_min_score.py"), "--model", "shelf",
                           "--rigs", "campus", "--scenes", "1"], capture_output=True, text=True, timeout=300, cwd=root)
    assert done.returncode != 0
    assert "--rigs: shelf was trained for builtin:shelf, not for the campus rig" in done.stderr


def test_shelf_keypoint_folders_are_read_by_infer_and_give_their_people(tmp_path) -> None:
    """scripts/make_shelf_keypoints.py writes OpenPose JSON that infer reads as the Shelf rig's five
    views; the refined people land on the saved truth."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, str(root / "scripts" / "make_shelf_keypoints.py"), str(tmp_path / "kp"),
                           "--frames", "3", "--people", "2"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert sorted(p.name for p in (tmp_path / "kp").iterdir()) == [f"{c}_json" for c in range(5)] + ["truth.npz"]
    truth = np.load(tmp_path / "kp" / "truth.npz")["poses"]
    assert truth.shape == (3, 2, 17, 3)
    assert main(["infer", "--rig", "builtin:shelf", "--keypoints", str(tmp_path / "kp"), "--skeleton", "coco17",
                 "--model", "universal_cpu", "--threads", "1", "--no-progress", "--out", str(tmp_path / "p.jsonl")]) == 0
    frames = [json.loads(line) for line in (tmp_path / "p.jsonl").read_text().splitlines()]
    assert [f["frame"] for f in frames] == [0, 1, 2]
    for f in frames:
        found = np.array([p["joints"] for p in f["people"]])
        assert len(found) == 2
        errors = np.linalg.norm(truth[f["frame"]][:, None] - found[None], axis=-1).mean(-1).min(1)
        assert errors.max() < 60.0, errors  # 3 px noise re-triangulated from five views
