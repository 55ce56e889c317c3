"""The training losses' settings (LossConfig) live on the training side: the ``loss`` section of a
training config, or the loss keys older configs put in ``model.overrides``; the model's config
holds none of them."""

from __future__ import annotations

import pytest
import torch

from fastervoxelpose.core.config import TRAINING_ONLY_KEYS, ModelConfig
from fastervoxelpose.models import FasterVoxelPose, LossConfig, LossWeights, PoseTargets
from fastervoxelpose.training.config import build_loss_config, build_model_config, load_config

from test_models_support import batch, panoptic_rig, small_config
from test_training import write_config


def test_the_loss_section_and_the_old_override_keys_give_the_same_losses(tmp_path):
    new = load_config(write_config(tmp_path, "new.yaml", loss={
        "sigma_mm": 150.0, "train_proposals": "ground_truth", "loss_weights": {"fused": 2.0}}))
    old = load_config(write_config(tmp_path, "old.yaml"))
    old.model.overrides.update(sigma_mm=150.0, train_proposals="ground_truth", loss_weights={"fused": 2.0})
    expected = LossConfig(sigma_mm=150.0, train_proposals="ground_truth", loss_weights=LossWeights(fused=2.0))
    assert build_loss_config(new) == build_loss_config(old) == expected
    assert build_model_config(old.model) == build_model_config(new.model)
    assert not set(TRAINING_ONLY_KEYS) & set(build_model_config(old.model).to_dict())
    assert new.to_dict()["loss"]["loss_weights"]["fused"] == 2.0  # what the run's config.yaml records


def test_loss_errors_name_the_file_and_the_key(tmp_path):
    path = write_config(tmp_path, "bad.yaml", loss={"sigma_mm": -1.0})
    with pytest.raises(ValueError, match=r"bad.yaml: loss.sigma_mm: expected a finite value > 0, got -1.0"):
        load_config(path)
    with pytest.raises(ValueError, match=r"loss.loss_weights: unknown keys \['fuse'\]"):
        load_config(write_config(tmp_path, "w.yaml", loss={"loss_weights": {"fuse": 1.0}}))
    with pytest.raises(ValueError, match=r"loss.train_proposals: expected 'matched' or 'ground_truth'"):
        load_config(write_config(tmp_path, "p.yaml", loss={"train_proposals": "gt"}))
    both = write_config(tmp_path, "both.yaml", loss={"sigma_mm": 150.0})
    with pytest.raises(ValueError, match=r"both.yaml: model.overrides: \['sigma_mm'\] are loss settings"):
        load_config(both, {"model.overrides.sigma_mm": 120.0})
    with pytest.raises(ValueError, match=r"model.overrides.match_radius_mm: expected a finite value > 0"):
        load_config(write_config(tmp_path, "o.yaml"), {"model.overrides.match_radius_mm": 0.0})


def test_the_model_trains_with_the_loss_config_it_is_given():
    rig, cfg = panoptic_rig(), small_config()
    torch.manual_seed(0)
    model = FasterVoxelPose(cfg).train()
    hm, poses, n = batch(rig, cfg, [2])
    targets = PoseTargets(poses, n)
    default = model(hm, rig, targets)
    same = model(hm, rig, targets, loss_config=LossConfig())
    wide = model(hm, rig, targets, loss_config=LossConfig(sigma_mm=400.0, loss_weights={"box": 1.0}))
    for k in default.losses:
        assert torch.equal(default.losses[k], same.losses[k]), k
    assert not torch.equal(wide.losses["heatmap_2d"], default.losses["heatmap_2d"])
    torch.testing.assert_close(wide.losses["box"], default.losses["box"] * 10)
    with pytest.raises(ValueError, match="loss_config: given without targets"):
        model(hm, rig, loss_config=LossConfig())
    with pytest.raises(ValueError, match="loss_config: expected a LossConfig, got dict"):
        model(hm, rig, targets, loss_config={"sigma_mm": 1.0})


def test_old_model_configs_drop_the_training_keys():
    cfg = small_config()
    old = {**cfg.to_dict(), "sigma_mm": 200.0, "match_radius_mm": 500.0, "box_tolerance": 0.1,
           "train_proposals": "ground_truth", "loss_weights": {"fused": 5.0}}
    assert ModelConfig.from_dict(old) == cfg
    with pytest.raises(ValueError, match=r"unknown keys \['bogus'\]"):
        ModelConfig.from_dict({**old, "bogus": 1})
