"""Checkpoints: safetensors + JSON round trip, and the official ``.pth.tar`` layout loader.

The official-layout state dict is generated here by small stand-in modules that carry the
attribute names assumed in :mod:`fastervoxelpose.io.checkpoints` (derived from the architecture
description, not from the official code), filled with distinct random values."""

import dataclasses

import pytest
import torch
from torch import nn

from fastervoxelpose.io.checkpoints import (load_checkpoint, load_official_state_dict, read_checkpoint_metadata,
                                         save_checkpoint)
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose, PoseTargets

from test_models_support import batch, panoptic_rig, small_config


def test_config_round_trips_through_a_dict():
    cfg = small_config(min_score=0.25, box_margin_mm=150.0)
    d = cfg.to_dict()
    import json
    again = ModelConfig.from_dict(json.loads(json.dumps(d)))
    assert again == cfg and again.heatmap_geometry.image_to_heatmap.tolist() == d["heatmap_geometry"]["image_to_heatmap"]
    with pytest.raises(ValueError, match="unknown keys"):
        ModelConfig.from_dict({**d, "bogus": 1})
    # a checkpoint written before root_refinement existed gets the default
    del d["root_refinement"]
    assert ModelConfig.from_dict(d).root_refinement == "peak"
    assert small_config(root_refinement="offset").root_refinement == "offset"
    with pytest.raises(ValueError, match="root_refinement: 'offset' needs the offset branch"):
        small_config(root_refinement="offset", offset_head=False)
    with pytest.raises(ValueError, match="root_refinement: expected one of"):
        small_config(root_refinement="gauss")


def test_checkpoint_round_trip_reproduces_outputs_exactly(tmp_path):
    rig, cfg = panoptic_rig(), small_config(min_score=float("-inf"))
    model = FasterVoxelPose(cfg)
    hm, poses, n = batch(rig, cfg, [2, 1])
    # one training step so that BN statistics and weights differ from a fresh model
    model.train()
    model(hm, rig, PoseTargets(poses, n)).loss.backward()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    model.eval()
    path = tmp_path / "model.safetensors"
    save_checkpoint(model, path, extra={"epoch": 3})
    loaded = load_checkpoint(path)
    assert loaded.config == cfg and not loaded.training
    assert read_checkpoint_metadata(path)["extra"] == {"epoch": 3}
    with torch.no_grad():
        a, b = model(hm, rig), loaded(hm, rig)
    for field in ("poses", "scores", "valid", "roots", "boxes", "plane_poses", "bev_heatmap"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field


def test_not_a_checkpoint(tmp_path):
    from safetensors.torch import save_file
    path = tmp_path / "other.safetensors"
    save_file({"x": torch.zeros(1)}, str(path))
    with pytest.raises(ValueError, match="not a fastervoxelpose checkpoint"):
        load_checkpoint(path)


# --- stand-ins with the assumed official attribute names --------------------------------------
CONV = {1: nn.Conv1d, 2: nn.Conv2d}
BN = {1: nn.BatchNorm1d, 2: nn.BatchNorm2d}
DECONV = {1: nn.ConvTranspose1d, 2: nn.ConvTranspose2d}


class OfficialBasic(nn.Module):
    def __init__(self, d, i, o, k):
        super().__init__()
        self.block = nn.Sequential(CONV[d](i, o, k, padding=(k - 1) // 2), BN[d](o), nn.ReLU())


class OfficialRes(nn.Module):
    def __init__(self, d, i, o):
        super().__init__()
        self.res_branch = nn.Sequential(CONV[d](i, o, 3, padding=1), BN[d](o), nn.ReLU(),
                                        CONV[d](o, o, 3, padding=1), BN[d](o))
        self.skip_con = nn.Sequential() if i == o else nn.Sequential(CONV[d](i, o, 1), BN[d](o))


class OfficialUp(nn.Module):
    def __init__(self, d, i, o):
        super().__init__()
        self.block = nn.Sequential(DECONV[d](i, o, 2, stride=2), BN[d](o), nn.ReLU())


class OfficialEncoderDecoder(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.encoder_res1, self.encoder_res2 = OfficialRes(d, 32, 64), OfficialRes(d, 64, 128)
        self.mid_res, self.decoder_res2 = OfficialRes(d, 128, 128), OfficialRes(d, 128, 128)
        self.decoder_upsample2 = OfficialUp(d, 128, 64)
        self.decoder_res1 = OfficialRes(d, 64, 64)
        self.decoder_upsample1 = OfficialUp(d, 64, 32)
        self.skip_res1, self.skip_res2 = OfficialRes(d, 32, 32), OfficialRes(d, 64, 64)


class OfficialTrunkNet(nn.Module):
    def __init__(self, d, joints, out=None):
        super().__init__()
        self.front_layers = nn.Sequential(OfficialBasic(d, joints, 16, 7), OfficialRes(d, 16, 32))
        self.encoder_decoder = OfficialEncoderDecoder(d)
        if out is not None:
            self.output_layer = CONV[d](32, out, 1)


def official_head(out):
    return nn.Sequential(nn.Conv2d(32, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, out, 1))


class OfficialCenterNet(OfficialTrunkNet):
    def __init__(self, joints, offset):
        super().__init__(2, joints)
        self.hm, self.wh = official_head(1), official_head(2)
        if offset:
            self.reg = official_head(2)


class OfficialWeightNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(1, 32, 3, padding=1), nn.BatchNorm2d(32), nn.MaxPool2d(2), nn.ReLU())
        self.output = nn.Sequential(nn.Linear(32, 64), nn.ReLU(), nn.Linear(64, 1), nn.Sigmoid())


class OfficialModel(nn.Module):
    def __init__(self, joints, offset=False):
        super().__init__()
        self.backbone = nn.Conv2d(3, joints, 1)  # the 2D network: dropped by the loader
        self.pose_net = nn.Module()
        self.pose_net.center_net = OfficialCenterNet(joints, offset)
        self.pose_net.c2c_net = OfficialTrunkNet(1, joints, 1)
        self.joint_net = nn.Module()
        self.joint_net.conv_net = OfficialTrunkNet(2, joints, joints)
        self.joint_net.weight_net = OfficialWeightNet()


def official_state_dict(joints, offset=False, prefix="module."):
    torch.manual_seed(1)
    state = OfficialModel(joints, offset).state_dict()
    filled = {}
    for key, value in state.items():
        if value.is_floating_point():
            value = torch.randn_like(value).abs() + 0.1 if "running_var" in key else torch.randn_like(value)
        filled[prefix + key] = value
    return filled


@pytest.mark.parametrize("offset", [False, True])
def test_official_layout_loads_every_tensor_into_its_place(offset, tmp_path):
    cfg = small_config(offset_head=offset)
    official = official_state_dict(cfg.num_joints, offset)
    path = tmp_path / "model_best.pth.tar"
    torch.save({"state_dict": official, "epoch": 1}, str(path))
    model = load_official_state_dict(FasterVoxelPose(cfg), path)
    ours = model.state_dict()
    pairs = {
        "birds_eye.trunk.0.0.weight": "pose_net.center_net.front_layers.0.block.0.weight",
        "birds_eye.trunk.1.skip.1.running_var": "pose_net.center_net.front_layers.1.skip_con.1.running_var",
        "birds_eye.trunk.2.middle.1.body.3.weight": "pose_net.center_net.encoder_decoder.decoder_res2.res_branch.3.weight",
        "birds_eye.trunk.2.up1.0.weight": "pose_net.center_net.encoder_decoder.decoder_upsample1.block.0.weight",
        "birds_eye.heatmap_head.2.bias": "pose_net.center_net.hm.2.bias",
        "birds_eye.size_head.0.weight": "pose_net.center_net.wh.0.weight",
        "height.trunk.2.down2.1.skip.0.weight": "pose_net.c2c_net.encoder_decoder.encoder_res2.skip_con.0.weight",
        "height.output.weight": "pose_net.c2c_net.output_layer.weight",
        "plane_net.trunk.2.skip2.body.0.weight": "joint_net.conv_net.encoder_decoder.skip_res2.res_branch.0.weight",
        "plane_net.output.bias": "joint_net.conv_net.output_layer.bias",
        "weight_net.features.1.running_mean": "joint_net.weight_net.conv.1.running_mean",
        "weight_net.score.2.weight": "joint_net.weight_net.output.2.weight",
    }
    if offset:
        pairs["birds_eye.offset_head.2.weight"] = "pose_net.center_net.reg.2.weight"
    for mine, theirs in pairs.items():
        assert torch.equal(ours[mine], official["module." + theirs]), mine
    # every official tensor (backbone aside) landed somewhere, once
    floats = sorted(float(v.flatten()[0]) for k, v in official.items()
                    if v.is_floating_point() and not k.startswith("module.backbone."))
    assert floats == sorted(float(v.flatten()[0]) for v in ours.values() if v.is_floating_point())


def test_official_layout_errors_name_the_key():
    cfg = small_config(offset_head=False)
    official = official_state_dict(cfg.num_joints, prefix="")
    official.pop("joint_net.conv_net.output_layer.bias")
    with pytest.raises(ValueError, match="missing key 'joint_net.conv_net.output_layer.bias'"):
        load_official_state_dict(FasterVoxelPose(cfg), official)
    official = official_state_dict(cfg.num_joints, prefix="")
    official["pose_net.extra.weight"] = torch.zeros(1)
    with pytest.raises(ValueError, match="does not know"):
        load_official_state_dict(FasterVoxelPose(cfg), official)
    with pytest.raises(ValueError, match="missing key"):  # the released code has no offset head
        load_official_state_dict(FasterVoxelPose(dataclasses.replace(cfg, offset_head=True)),
                                 official_state_dict(cfg.num_joints, prefix=""))


def test_a_used_model_deep_copies_and_pickles(tmp_path):
    import copy
    rig, cfg = panoptic_rig(), small_config(min_score=float("-inf"))
    model = FasterVoxelPose(cfg).eval()
    hm, _, _ = batch(rig, cfg, [1])
    with torch.no_grad():
        a = model(hm, rig)
        b = copy.deepcopy(model)(hm, rig)
        torch.save(model, tmp_path / "whole.pt")
        c = torch.load(tmp_path / "whole.pt", weights_only=False)(hm, rig)
    assert torch.equal(a.poses, b.poses) and torch.equal(a.poses, c.poses)
