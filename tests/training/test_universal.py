"""Randomised-rig training (the ``universal`` model): random rigs and spaces, the shared rig of
a step, the config section, a short training run and pointing a model at another rig/space."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import yaml

from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.core.geometry import HeatmapGeometry
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.core.space import Space
from fastervoxelpose.datasets.synthetic import PosePool
from fastervoxelpose.training import Trainer, config_from_dict
from fastervoxelpose.training.config import DataSection, ModelSection, RandomRigs, build_model_config
from fastervoxelpose.rigs.formats import load_rig
from fastervoxelpose.core.space import regrid_space
from fastervoxelpose.training.data import (RandomRigDataset, collate, random_rig, 
                                           standing_coco17)
from fastervoxelpose.runtime.zoo import available_models

TINY_RANDOM = {
    "name": "tiny_universal",
    "seed": 0,
    "model": {"preset": "shelf", "overrides": {
        "space": {"size_mm": [4000.0, 4000.0, 2000.0], "center_mm": [0.0, 0.0, 800.0], "voxels": [16, 16, 8]},
        "heatmap_geometry": {"letterbox": [[1032, 776], [800, 608], [50, 38]]},
        "cube_voxels": 8, "max_people": 3}},
    "data": {"source": "synthetic", "rig": "builtin:shelf", "poses": "standing", "max_people": 2,
             "heatmap_sigma": 1.5,
             "random_rigs": {"cameras": [3, 5], "space_voxels_xy": [12, 20], "space_center_jitter_mm": 500.0,
                             "image_sizes": [[640, 480], [480, 640]], "heatmap_sizes": [[40, 32], [48, 28]]}},
    "optim": {"lr": 1.0e-3, "ground_truth_proposal_steps": 2},
    "run": {"steps": 4, "batch_size": 2, "checkpoint_every": 2, "log_every": 2, "threads": 1,
            "precision": "fp32", "progress": "off"},
}


def shelf_config() -> ModelConfig:
    return build_model_config(ModelSection(preset="shelf", overrides={"cube_voxels": 32}))


def test_random_rigs_cover_the_ranges_and_keep_the_voxel_spacing():
    base = shelf_config().space
    spec = RandomRigs()
    counts, sizes = set(), set()
    for step in range(40):
        setup = random_rig(spec, base, np.random.default_rng([0, step]), (0, step))
        n = len(setup.rig)
        assert 3 <= n <= 12
        counts.add(n)
        nx, ny, nz = setup.space.voxels
        assert nx % 4 == 0 and ny % 4 == 0 and 48 <= nx <= 120 and 48 <= ny <= 120 and nz == base.voxels[2]
        np.testing.assert_allclose(setup.space.spacing_mm, base.spacing_mm, rtol=1e-9)
        sizes.add(setup.geometry.image_size)
        centre = np.asarray(setup.space.center_mm)
        for cam in setup.rig:
            assert cam.image_size == setup.geometry.image_size
            # every camera looks into the space: a point above the centre region is in front of it
            assert cam.world_to_camera(centre[None])[0, 2] > 0
        # the look-at points lie inside the space, so most cameras see its centre area
        px, ok = setup.rig.project(np.array([[*centre[:2], 1000.0]]))
        assert ok.sum() >= 1
    assert len(counts) >= 6 and len(sizes) >= 4
    again = random_rig(spec, base, np.random.default_rng([0, 7]), (0, 7))
    first = random_rig(spec, base, np.random.default_rng([0, 7]), (0, 7))
    np.testing.assert_array_equal(again.rig.packed(), first.rig.packed())


def test_regrid_space_keeps_the_box_at_another_spacing():
    campus = build_model_config(ModelSection(preset="campus")).space  # 12 m at 151.9 mm
    regridded = regrid_space(campus, shelf_config().space.spacing_mm)
    assert regridded.voxels == (120, 120, 20)
    np.testing.assert_allclose(regridded.spacing_mm, shelf_config().space.spacing_mm)
    assert abs(regridded.size_mm[0] - 12000.0) < 101.3 and regridded.center_mm == campus.center_mm
    with pytest.raises(ValueError, match="spacing_mm"):
        regrid_space(campus, [0.0, 1.0, 1.0])


def test_a_step_shares_one_rig_and_mixed_batches_are_refused():
    spec = RandomRigs(cameras=[3, 4], space_voxels_xy=[12, 16], image_sizes=[[640, 480]], heatmap_sizes=[[40, 32]])
    tiny = ModelConfig(space=Space((3000.0, 3000.0, 2000.0), (0.0, 0.0, 800.0), (12, 12, 8)),
                       heatmap_geometry=HeatmapGeometry.letterbox((640, 480), (160, 128), (40, 32)),
                       num_joints=17, skeleton="coco17", root_joints=(11, 12))
    ds = RandomRigDataset(PosePool(standing_coco17()), tiny, DataSection(poses="standing", max_people=2, random_rigs=spec),
                          seed=3, length=8, group=2)
    items = [ds[i] for i in range(4)]
    assert items[0]["setup"].key == items[1]["setup"].key == (3, 0)
    assert items[2]["setup"].key == (3, 1)
    batch = collate(items[:2])
    assert batch["setup"] is items[0]["setup"]
    assert batch["heatmaps"].shape[:2] == (2, len(items[0]["setup"].rig))
    with pytest.raises(ValueError, match="share one random rig"):
        collate(items[1:3])


def test_config_section_is_checked():
    doc = yaml.safe_load(yaml.safe_dump(TINY_RANDOM))
    cfg = config_from_dict(doc)
    assert isinstance(cfg.data.random_rigs, RandomRigs) and cfg.data.random_rigs.cameras == [3, 5]
    assert config_from_dict(cfg.to_dict()).data.random_rigs == cfg.data.random_rigs  # round trip
    doc["data"]["random_rigs"] = {"camras": [3, 5]}
    with pytest.raises(ValueError, match=r"data.random_rigs: unknown keys \['camras'\]"):
        config_from_dict(doc)
    doc["data"]["random_rigs"] = {"space_voxels_xy": [10, 20]}
    with pytest.raises(ValueError, match="space_voxels_xy: expected multiples of 4"):
        config_from_dict(doc)
    doc["data"]["random_rigs"] = {"cameras": [5, 3]}
    with pytest.raises(ValueError, match="data.random_rigs.cameras"):
        config_from_dict(doc)


def test_training_on_random_rigs_runs_and_init_loads_weights(tmp_path):
    doc = yaml.safe_load(yaml.safe_dump(TINY_RANDOM))
    doc["run"]["output_dir"] = str(tmp_path / "a")
    first = Trainer(config_from_dict(doc)).train()
    assert first.steps == 4 and all(np.isfinite(v) for v in first.last_losses.values())
    doc["run"]["output_dir"] = str(tmp_path / "b")
    doc["run"]["steps"] = 1
    doc["model"]["init"] = str(first.final_path)
    trainer = Trainer(config_from_dict(doc))
    from fastervoxelpose.io.checkpoints import load_checkpoint
    start = load_checkpoint(first.final_path).state_dict()
    for k, v in trainer.model.state_dict().items():
        assert torch.equal(v, start[k]), k
    # the final weights record what they started from as it was when training read it
    second = trainer.train()
    from fastervoxelpose.io.checkpoints import read_checkpoint_metadata
    record = read_checkpoint_metadata(second.final_path)["extra"]["init"]
    assert (record["from"], record["steps"]) == (str(first.final_path), 4)
    # weights without the coverage input start a model with it: the coverage channels at zero
    doc["run"]["output_dir"] = str(tmp_path / "c")
    doc["model"]["overrides"]["coverage_input"] = True
    widened = Trainer(config_from_dict(doc))
    first_conv = widened.model.state_dict()["birds_eye.trunk.0.0.weight"]
    assert torch.equal(first_conv[:, :17], start["birds_eye.trunk.0.0.weight"])
    assert not first_conv[:, 17:].any()
    after = widened.train()
    assert after.steps == 1 and all(np.isfinite(v) for v in after.last_losses.values())
    assert load_checkpoint(after.final_path).config.coverage_input
    # weights of wider networks start narrower ones (the CPU-sized family)
    doc["run"]["output_dir"] = str(tmp_path / "d")
    doc["model"]["overrides"].update(coverage_input=False, detector_width=16, joint_width=16, weight_width=16)
    from fastervoxelpose.io.checkpoints import narrowed_state_dict
    narrowed = Trainer(config_from_dict(doc))
    expected = narrowed_state_dict(start, narrowed.model.state_dict())
    assert narrowed.model.birds_eye.trunk[0][0].weight.shape[0] == 8
    for k, v in narrowed.model.state_dict().items():
        assert torch.equal(v, expected[k]), k
    for key in ("detector_width", "joint_width", "weight_width"):
        del doc["model"]["overrides"][key]
    doc["model"]["overrides"]["coverage_input"] = False
    doc["model"]["overrides"]["cube_voxels"] = 8
    doc["model"]["overrides"]["offset_head"] = False
    with pytest.raises(ValueError, match="model.init: .* other network shapes"):
        Trainer(config_from_dict(doc))


def test_adapt_to_another_space_and_geometry_runs_the_same_weights():
    torch.manual_seed(0)
    cfg = ModelConfig(space=Space((4000.0, 4000.0, 2000.0), (450.0, -320.0, 800.0), (16, 16, 8)),
                      heatmap_geometry=HeatmapGeometry.letterbox((1032, 776), (200, 152), (50, 38)),
                      num_joints=17, skeleton="coco17", root_joints=(11, 12), cube_voxels=8, max_people=2)
    model = FasterVoxelPose(cfg).eval()
    campus = load_rig("builtin:campus")
    geometry = HeatmapGeometry.letterbox((360, 288), (160, 128), (40, 32))
    model.adapt(Space((6000.0, 6000.0, 2000.0), (3000.0, 4500.0, 1000.0), (16, 16, 8)), geometry, regrid=True)
    assert model.config.space.voxels == (24, 24, 8)  # 6 m at the model's 266.7 mm spacing
    np.testing.assert_allclose(model.config.space.spacing_mm, cfg.space.spacing_mm)
    out = model(torch.rand(1, len(campus), 17, 32, 40), campus)
    assert out.bev_heatmap.shape == (1, 24, 24)


@pytest.mark.skipif("universal" not in available_models(), reason="the shipped 'universal' model is not installed")
def test_shipped_universal_model_runs_on_a_rig_and_space_it_never_saw():
    from fastervoxelpose.runtime.zoo import load_universal, model_info

    campus = load_rig("builtin:campus")
    model = load_universal(campus, Space((12000.0, 12000.0, 2000.0), (3000.0, 4500.0, 1000.0), (80, 80, 20)),
                           heatmap_size=(200, 160))
    assert model.config.space.voxels == (120, 120, 20) and model.config.heatmap_geometry.image_size == (360, 288)
    with torch.no_grad():
        out = model(np.zeros((1, 3, 160, 200, 17), np.float32), campus)
    assert out.bev_heatmap.shape == (1, 120, 120) and not out.valid.any()
    extra = model_info("universal")["extra"]
    assert extra["training_config"]["data"]["random_rigs"]["cameras"] == [3, 12]
    assert "rig_results" in extra


STUDY_RIGS = {"shelf": "configs/shelf.yaml", "campus": "configs/campus.yaml", "panoptic": "configs/panoptic.yaml",
              "pose2sim": "configs/eval/pose2sim.yaml"}


@pytest.mark.parametrize("rig", sorted(STUDY_RIGS))
def test_each_study_control_trains_where_eval_adapt_points_the_universal_model(rig: str):
    """scripts/universal_study.sh compares the universal model with a control trained on one rig;
    the comparison is only fair if the control's space, heatmap geometry, rig and scenes are the
    ones ``eval --adapt`` gives the universal model on that rig's config."""
    from pathlib import Path

    from fastervoxelpose.training.config import load_config

    repo = Path(__file__).resolve().parents[2]
    control = load_config(repo / "configs" / "matched" / f"{rig}.yaml")
    target = load_config(repo / STUDY_RIGS[rig])
    universal = load_config(repo / "configs" / "universal.yaml")
    trained = build_model_config(control.model)
    model = FasterVoxelPose(build_model_config(universal.model))
    wanted = build_model_config(target.model)
    model.adapt(wanted.space, wanted.heatmap_geometry, regrid=True)
    assert trained.space.voxels == model.config.space.voxels
    np.testing.assert_allclose(trained.space.size_mm, model.config.space.size_mm, rtol=1e-12)
    np.testing.assert_allclose(trained.space.center_mm, model.config.space.center_mm)
    assert trained.heatmap_geometry.heatmap_size == model.config.heatmap_geometry.heatmap_size
    assert trained.heatmap_geometry.image_size == model.config.heatmap_geometry.image_size
    np.testing.assert_allclose(trained.heatmap_geometry.image_to_heatmap, model.config.heatmap_geometry.image_to_heatmap)
    assert trained.skeleton == model.config.skeleton and trained.cube_voxels == model.config.cube_voxels
    assert control.data.rig == target.data.rig and control.data.random_rigs is None
    for key in ("max_people", "heatmap_sigma", "detector_noise", "holdout_trials", "mocap"):
        assert getattr(control.data, key) == getattr(target.data, key), key
    # the universal recipe: same start, optimizer and schedule
    assert control.model.init == universal.model.init == "shelf"
    assert (control.optim, control.run.steps, control.seed) == (universal.optim, universal.run.steps, universal.seed)
