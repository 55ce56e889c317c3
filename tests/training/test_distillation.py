"""Distillation of a teacher's plane network (``model.teacher``, ``loss.loss_weights.distill``):
the KL of the soft-argmax distributions, the model's ``distill`` loss, a run that trains with a
wider teacher, and the errors of a teacher that cannot teach."""

from __future__ import annotations

import copy
import csv

import pytest
import torch

from fastervoxelpose.models import FasterVoxelPose, LossConfig, PoseTargets
from fastervoxelpose.models.losses import plane_distillation
from fastervoxelpose.models.networks import PlaneNet
from fastervoxelpose.training import Trainer, load_config

from test_models_support import batch, panoptic_rig, small_config
from test_training import write_config


def test_plane_distillation_is_the_kl_of_the_soft_argmax_distributions():
    torch.manual_seed(0)
    student, teacher = torch.rand(4, 3, 5, 5), torch.rand(4, 3, 5, 5)
    beta = 7.0
    p = torch.softmax(beta * teacher.flatten(-2), -1)
    q = torch.softmax(beta * student.flatten(-2), -1)
    expected = (p * (p.log() - q.log())).sum(-1).mean()
    torch.testing.assert_close(plane_distillation(student, teacher, beta), expected)
    assert float(plane_distillation(teacher, teacher, beta)) == pytest.approx(0.0, abs=1e-6)
    # a constant offset of a map does not move its distribution
    assert float(plane_distillation(teacher + 3.0, teacher, beta)) == pytest.approx(0.0, abs=1e-5)
    assert float(plane_distillation(student, teacher, beta)) > 0.01


@pytest.fixture(scope="module")
def rig():
    return panoptic_rig()


@pytest.mark.parametrize("mode", ["matched", "ground_truth"])
def test_the_distill_loss_trains_the_student_and_leaves_the_teacher(rig, mode):
    cfg = small_config()
    losses = LossConfig(train_proposals=mode, match_radius_mm=5000.0, loss_weights={"distill": 2.0})
    hm, poses, n = batch(rig, cfg, [2])
    torch.manual_seed(0)
    model = FasterVoxelPose(cfg).train()
    # the student's own network (in training mode, as the student) teaches nothing
    own = model(hm, rig, PoseTargets(poses, n), loss_config=losses, teacher=copy.deepcopy(model.plane_net).train())
    assert float(own.losses["distill"].detach()) == pytest.approx(0.0, abs=1e-5)
    teacher = PlaneNet(cfg.num_joints, width=2 * cfg.joint_width).eval().requires_grad_(False)
    out = model(hm, rig, PoseTargets(poses, n), loss_config=losses, teacher=teacher)
    assert float(out.losses["distill"].detach()) > 0.0
    plain = model(hm, rig, PoseTargets(poses, n), loss_config=losses)
    assert "distill" not in plain.losses
    for k in ("plane", "fused"):  # the ground-truth losses are the same with or without a teacher
        torch.testing.assert_close(out.losses[k], plain.losses[k])
    out.losses["distill"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.plane_net.parameters() if p.dim() > 1)
    assert all(p.grad is None for p in teacher.parameters())
    with pytest.raises(ValueError, match="teacher: given without targets"):
        model(hm, rig, teacher=teacher)


def test_a_narrow_run_learns_from_a_wide_teacher(tmp_path):
    wide = write_config(tmp_path, "wide.yaml", run={"output_dir": str(tmp_path / "wide"), "steps": 2})
    Trainer(load_config(wide)).train()
    teacher = tmp_path / "wide" / "final.safetensors"
    narrow = {"model.overrides.joint_width": 16, "model.overrides.weight_width": 16}
    path = write_config(tmp_path, run={"output_dir": str(tmp_path / "narrow"), "log_every": 1, "steps": 3})
    result = Trainer(load_config(path, {**narrow, "model.teacher": str(teacher),
                                        "loss.loss_weights.distill": 50.0})).train()
    assert result.steps == 3
    with open(tmp_path / "narrow" / "train.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and all(float(r["distill"]) > 0 for r in rows)
    assert all(float(r["total"]) > float(r["distill"]) for r in rows)  # the ground-truth losses are still there


def test_a_teacher_that_cannot_teach_is_refused(tmp_path):
    wide = write_config(tmp_path, "wide.yaml", run={"output_dir": str(tmp_path / "wide"), "steps": 1})
    Trainer(load_config(wide)).train()
    teacher = str(tmp_path / "wide" / "final.safetensors")
    path = write_config(tmp_path, run={"output_dir": str(tmp_path / "run")})
    with pytest.raises(ValueError, match="loss.loss_weights.distill: expected > 0 with model.teacher"):
        Trainer(load_config(path, {"model.teacher": teacher}))
    with pytest.raises(ValueError, match="loss.loss_weights.distill: expected > 0 with model.teacher and 0 without"):
        Trainer(load_config(path, {"loss.loss_weights.distill": 1.0}))
    with pytest.raises(ValueError, match="model.teacher: .* has cube_voxels 8, this model 12"):
        Trainer(load_config(path, {"model.teacher": teacher, "loss.loss_weights.distill": 1.0,
                                   "model.overrides.cube_voxels": 12}))
