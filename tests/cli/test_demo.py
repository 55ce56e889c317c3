"""``fastervoxelpose demo`` runs end to end from package data only, writing JSONL and pictures;
with the shipped ``universal`` model installed (the default), its metrics on held-out mocap people are checked."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from fastervoxelpose.io.checkpoints import save_checkpoint
from fastervoxelpose.cli import main
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.io.results import read_jsonl
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.runtime.zoo import available_models



def test_demo_end_to_end_untrained_small_model(tmp_path, capsys):
    torch.manual_seed(0)
    model = tmp_path / "m.safetensors"
    save_checkpoint(FasterVoxelPose(ModelConfig.shelf(cube_voxels=16, max_people=4, min_score=-1.0)), model)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--model", str(model), "--frames", "2", "--refine", "none"]) == 0
    text = capsys.readouterr().out
    assert "[shelf]" in text and "AP@25" in text and "MPJPE" in text and "[pose2sim]" in text
    assert "frame  95:" in text  # packaged OpenPose frames 0, 5, ..., 95 numbered from their names
    shelf = read_jsonl(out / "shelf_poses.jsonl")
    assert [d["frame"] for d in shelf] == [0, 1]
    p2s = read_jsonl(out / "pose2sim_poses.jsonl")
    assert [d["frame"] for d in p2s] == list(range(0, 100, 5))
    assert all(len(d["people"]) == 4 and d["people"][0]["skeleton"] == "coco17" for d in p2s)
    for part in ("shelf", "pose2sim"):
        for kind in ("bev", "planes", "3d", "views"):
            png = out / part / f"frame_000000_{kind}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_untrained_fallback_is_labelled(monkeypatch, tmp_path, capsys):
    import fastervoxelpose.cli.demo as demo
    import fastervoxelpose.runtime.zoo as zoo

    monkeypatch.setattr(zoo, "available_models", lambda: [])
    model, origin, trained = demo.demo_model(None)
    assert not trained and "UNTRAINED" in origin


@pytest.mark.skipif("universal" not in available_models(), reason="the shipped 'universal' model is not installed")
def test_demo_shipped_model_finds_exactly_the_held_out_people(tmp_path, capsys):
    """The demo's default, the best shipped model, verified and refined: the Shelf part finds the
    true number of people in every frame."""
    assert main(["demo", "--out", str(tmp_path), "--parts", "shelf", "--frames", "4", "--no-pictures"]) == 0
    text = capsys.readouterr().out
    assert "shipped model 'universal'" in text
    frames = [s for s in text.splitlines() if "people in the scene" in s]
    assert len(frames) == 4
    for line in frames:
        truth, found = re.search(r"(\d+) people in the scene, (\d+) found", line).groups()  # type: ignore[union-attr]
        assert truth == found, line
    line = next(s for s in text.splitlines() if "metrics over" in s)
    ap150 = float(line.split("AP@150")[1].split()[0])
    mpjpe = float(line.split("MPJPE")[1].split()[0])
    assert ap150 > 0.9 and mpjpe < 10, line
    shelf = read_jsonl(tmp_path / "shelf_poses.jsonl")
    assert all(np.isfinite(np.asarray(p["joints"])).all() and len(p["confidence"]) == 17
               for d in shelf for p in d["people"])
