"""The Python examples of docs/api.md and docs/MODEL_ZOO.md run as written, given the inputs
their text says the reader brings (heatmaps of the right shape, a rig, ground truth)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from fastervoxelpose.bench import panoptic_rig, scene_poses

DOCS = Path(__file__).resolve().parents[1] / "docs"


def python_blocks(name: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (DOCS / name).read_text(), flags=re.S)



def test_api_embedding_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    poses = torch.from_numpy(scene_poses(1)).float()[None]  # (B=1, M=1, 15, 3) mm
    namespace = {
        "rig": panoptic_rig(),
        "heatmaps": torch.rand(1, 5, 15, 128, 240) * 0.1,
        "gt_poses": poses,
        "gt_counts": torch.tensor([1]),
        "gt_visibility": torch.ones(1, 1, 15),
    }
    (block,) = python_blocks("api.md")
    exec(compile(block, "docs/api.md", "exec"), namespace)
    assert (tmp_path / "model.safetensors").exists()
    assert namespace["out"].poses.shape == (1, namespace["config"].max_people, 15, 3)


def test_model_zoo_example_runs():
    from fastervoxelpose.runtime.zoo import available_models, load_model

    if "shelf" not in available_models():
        pytest.skip("the shelf model is not shipped in this checkout")
    config = load_model("shelf").config
    width, height = config.heatmap_geometry.heatmap_size
    namespace = {"heatmaps": np.zeros((1, 5, height, width, 17), np.float32)}
    (block,) = python_blocks("MODEL_ZOO.md")
    exec(compile(block, "docs/MODEL_ZOO.md", "exec"), namespace)
    assert namespace["out"].poses.shape[-2:] == (17, 3)
