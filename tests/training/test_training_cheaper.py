"""The cheaper training step: the joint-network subset (``optim.joint_people``, ``PoseTargets.joint_mask``):
the people drawn, what the joint network then sees and trains on, a short run with it."""

from __future__ import annotations

import csv

import pytest
import torch

from fastervoxelpose.io.checkpoints import read_checkpoint_metadata
from fastervoxelpose.models import FasterVoxelPose, LossConfig, PoseTargets
from fastervoxelpose.training import Trainer, load_config
from fastervoxelpose.training.loop import joint_subset

from test_models_support import batch, panoptic_rig, small_config
from test_training import weights, write_config


@pytest.fixture(scope="module")
def rig():
    return panoptic_rig()


def test_joint_subset_draws_at_most_n_distinct_people_per_sample():
    num = torch.tensor([0, 1, 5, 10])
    mask = joint_subset(num, 10, torch.tensor([7, 8, 9, 10]), seed=3, people=2)
    assert mask.sum(1).tolist() == [0, 1, 2, 2]
    assert not mask[2, 5:].any()  # only real people
    assert torch.equal(mask, joint_subset(num, 10, torch.tensor([7, 8, 9, 10]), seed=3, people=2))
    draws = {tuple(joint_subset(torch.tensor([10]), 10, torch.tensor([i]), 3, 2)[0].nonzero().flatten().tolist())
             for i in range(40)}
    assert len(draws) > 10  # a function of the sample index: different samples, different people
    assert joint_subset(torch.tensor([3]), 4, torch.tensor([0]), 0, people=5).sum() == 3


def test_ground_truth_proposals_train_on_exactly_the_masked_people(rig):
    cfg, losses = small_config(), LossConfig(train_proposals="ground_truth")
    hm, poses, n = batch(rig, cfg, [3])
    torch.manual_seed(0)
    model = FasterVoxelPose(cfg).train()
    everyone = model(hm, rig, PoseTargets(poses, n, joint_mask=torch.ones(1, poses.shape[1], dtype=torch.bool)),
                     loss_config=losses)
    plain = model(hm, rig, PoseTargets(poses, n), loss_config=losses)
    for k in ("plane", "fused"):
        assert torch.equal(everyone.losses[k], plain.losses[k])
    mask = torch.zeros(1, poses.shape[1], dtype=torch.bool)
    mask[0, 1] = True  # the second person only
    subset = model(hm, rig, PoseTargets(poses, n, joint_mask=mask), loss_config=losses)
    alone = model(hm, rig, PoseTargets(poses[:, 1:2], torch.tensor([1])), loss_config=losses)
    for k in ("plane", "fused"):
        torch.testing.assert_close(subset.losses[k], alone.losses[k])
        assert not torch.equal(subset.losses[k], plain.losses[k])
    for k in ("heatmap_2d", "box", "heatmap_1d"):  # the detector still trains on everyone
        assert torch.equal(subset.losses[k], plain.losses[k])


def test_matched_proposals_of_unmasked_people_skip_the_joint_network(rig):
    cfg, losses = small_config(max_people=24), LossConfig(train_proposals="matched", match_radius_mm=5000.0)
    model = FasterVoxelPose(cfg).train()
    hm, poses, n = batch(rig, cfg, [2, 1])
    mask = torch.zeros(2, poses.shape[1], dtype=torch.bool)
    mask[0, 0] = True  # sample 0: its first person; sample 1: nobody
    out = model(hm, rig, PoseTargets(poses, n, joint_mask=mask), loss_config=losses)
    ran = out.poses.abs().sum((-1, -2)) > 0
    assert bool(ran.any()) and torch.equal(ran, out.valid & (out.matched == 0) & torch.tensor([[True], [False]]))
    out.loss.backward()
    assert all(p.grad is not None for p in model.plane_net.parameters())
    with pytest.raises(ValueError, match="targets.joint_mask"):
        model(hm, rig, PoseTargets(poses, n, joint_mask=mask[:1]))


def test_a_run_with_the_subset_trains_and_validates(tmp_path):
    path = write_config(tmp_path, optim={"joint_people": 1},
                        run={"val_every": 8, "val_scenes": 2, "output_dir": str(tmp_path / "run")},
                        data={"max_people": 3})
    result = Trainer(load_config(path)).train()
    assert result.steps == 8 and all(torch.isfinite(torch.tensor(v)) for v in result.last_losses.values())
    bad = write_config(tmp_path, "bad.yaml", optim={"joint_people": -1})
    with pytest.raises(ValueError, match="optim.joint_people"):
        load_config(bad)


def test_the_log_records_cpu_seconds_and_a_resume_continues_them(tmp_path):
    path = write_config(tmp_path, run={"output_dir": str(tmp_path / "run"), "log_every": 1, "steps": 4,
                                       "checkpoint_every": 2})
    cfg = load_config(path, {"run.time_limit_s": 1e-6})  # stops after the first step
    Trainer(cfg).train()
    Trainer(load_config(path)).train(resume=True)
    with open(tmp_path / "run" / "train.csv", newline="") as f:
        cpu = [float(row["cpu_s"]) for row in csv.DictReader(f)]
    assert len(cpu) == 4 and all(c > 0 for c in cpu) and cpu == sorted(cpu)


def test_a_kept_detector_trains_only_the_joint_network(tmp_path):
    """``optim.train_detector: false``: the detection networks leave the run exactly as they
    started (weights and BatchNorm statistics), the joint network trains; with
    ``model.detector_init`` they start as another run's detector (the joint network as
    ``model.init``'s), and the record names both; either option's errors name it."""
    for name, seed in (("start", 0), ("donor", 5)):
        path = write_config(tmp_path, f"{name}.yaml", seed=seed, run={"output_dir": str(tmp_path / name), "steps": 2})
        Trainer(load_config(path)).train()
    init, donor = tmp_path / "start" / "final.safetensors", tmp_path / "donor" / "final.safetensors"
    is_detector = lambda k: k.split(".")[0] in ("birds_eye", "height")  # noqa: E731
    for run, model in (("kept", {"init": str(init)}), ("spliced", {"init": str(init), "detector_init": str(donor)})):
        path = write_config(tmp_path, f"{run}.yaml", model=model, optim={"train_detector": False},
                            run={"output_dir": str(tmp_path / run), "steps": 4})
        assert Trainer(load_config(path)).train().steps == 4
        before, after = weights(init), weights(tmp_path / run / "final.safetensors")
        detector_from = weights(donor) if "detector_init" in model else before
        detector = [k for k in before if is_detector(k)]
        assert detector and any(k.endswith("running_mean") for k in detector)
        for k in detector:
            assert torch.equal(detector_from[k], after[k]), (run, k)
        joint = [k for k in before if not is_detector(k) and before[k].is_floating_point()]
        assert all(k.split(".")[0] in ("plane_net", "weight_net") for k in joint)
        assert any(not torch.equal(before[k], after[k]) for k in joint), run
    record = read_checkpoint_metadata(tmp_path / "spliced" / "final.safetensors")["extra"]
    assert record["training_config"]["model"]["detector_init"] == str(donor) and "detector_init" in record
    bad = write_config(tmp_path, "bad.yaml", optim={"train_detector": False})
    with pytest.raises(ValueError, match="optim.train_detector"):
        load_config(bad)
    other = write_config(tmp_path, "other.yaml", model={"detector_init": str(donor),
                                                         "overrides": {"detector_width": 16}},
                         run={"output_dir": str(tmp_path / "other")})
    with pytest.raises(ValueError, match="model.detector_init"):
        Trainer(load_config(other))
