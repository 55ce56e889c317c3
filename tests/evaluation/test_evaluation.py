"""Evaluation: the metric plumbing on perfect predictions, the eval command on held-out synthetic
scenes, Panoptic and Shelf/Campus-format data with detection inputs, and the model zoo."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import yaml

from fastervoxelpose.core.proposal_gates import apply_proposal_gates
from fastervoxelpose.core.skeletons import pose_root
from fastervoxelpose.io.checkpoints import load_checkpoint, read_checkpoint_metadata, save_checkpoint
from fastervoxelpose.cli import main as cli_main
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.evaluation.heldout import batches, evaluate_samples, format_table
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.models.losses import box_targets
from fastervoxelpose.training import build_model_config, config_from_dict
from fastervoxelpose.training.average import average_runs
from fastervoxelpose.rigs.formats import load_rig
from fastervoxelpose.training.data import SceneDataset, load_pose_sources
from fastervoxelpose.runtime import zoo

from test_training import TINY, _restore_torch_threads  # noqa: F401 (autouse fixture)

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


class Oracle(torch.nn.Module):
    """Returns the ground truth of the samples it is fed (in order) as its predictions; the
    proposal gates it is given keep or drop them (it has no bird's-eye map to recover into)."""

    def __init__(self, config: ModelConfig, samples: list[dict]):
        super().__init__()
        self.config, self.samples, self.k = config, samples, 0
        self.dummy = torch.nn.Parameter(torch.zeros(1))

    def forward(self, heatmaps, rig, proposal_gates=None):
        b = heatmaps.shape[0]
        chunk = self.samples[self.k:self.k + b]
        self.k += b
        poses = torch.stack([torch.as_tensor(s["poses"]) for s in chunk]).float()
        n = torch.as_tensor([s["num_people"] for s in chunk])
        valid = torch.arange(poses.shape[1])[None] < n[:, None]
        roots = pose_root(poses, self.config.root_joints)
        vis = torch.stack([torch.as_tensor(s["visibility"]) for s in chunk]).float()
        boxes = box_targets(poses, roots, vis, self.config.box_margin_mm, self.config.cube_size_mm,
                            self.config.visibility_threshold) * self.config.cube_size_mm
        scores = torch.where(valid, torch.rand(valid.shape), torch.full(valid.shape, float("-inf")))
        if proposal_gates is not None:
            valid = torch.as_tensor(apply_proposal_gates(proposal_gates, roots.double().numpy(), valid.numpy()))
        return SimpleNamespace(poses=poses, valid=valid, scores=scores, roots=roots, boxes=boxes,
                               recovered=torch.zeros_like(valid))


def tiny_dataset(count: int = 6):
    cfg = config_from_dict(TINY)
    model_cfg = build_model_config(cfg.model)
    rig = load_rig(cfg.data.rig)
    ds = SceneDataset(load_pose_sources(cfg.data, "coco17").train, rig, model_cfg, cfg.data, seed=5, length=count)
    return model_cfg, rig, ds


def test_perfect_predictions_score_perfectly():
    model_cfg, rig, ds = tiny_dataset()
    samples = [ds[i] for i in range(len(ds))]
    oracle = Oracle(model_cfg, samples)
    m = evaluate_samples(oracle, rig, batches(samples, 4))
    assert m["ap@25"] == pytest.approx(1.0, abs=1e-4) and m["mpjpe@500"] == 0.0
    assert m["recall@500"] == pytest.approx(1.0, abs=1e-4) and m["pcp3d"] == 1.0
    assert m["hdn_precision"] == 1.0 and m["hdn_recall"] == 1.0 and m["hdn_box_iou"] == pytest.approx(1.0)
    assert m["ground_truth"] == sum(s["num_people"] for s in samples)
    table = format_table({"oracle": m}, ["pcp3d", "ap@25", "mpjpe@500"])
    assert "100.00" in table and "oracle" in table


def test_untrained_model_never_crashes_and_counts_misses():
    model_cfg, rig, ds = tiny_dataset(3)
    torch.manual_seed(0)
    model = FasterVoxelPose(model_cfg)
    m = evaluate_samples(model, rig, batches(ds, 2))
    assert m["ground_truth"] > 0 and 0.0 <= m["pcp3d"] <= 1.0 and 0.0 <= m["hdn_recall"] <= 1.0


def test_eval_command_on_held_out_synthetic_scenes(tmp_path, capsys):
    model_cfg, _, _ = tiny_dataset(1)
    torch.manual_seed(0)
    ckpt = tmp_path / "tiny.safetensors"
    save_checkpoint(FasterVoxelPose(model_cfg), ckpt)
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    out = tmp_path / "metrics.json"
    rc = cli_main(["eval", "--model", str(ckpt), "--config", str(config), "--scenes", "4", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "ap@25" in text and "mpjpe@500" in text and str(ckpt) in text
    doc = json.loads(out.read_text())
    assert doc["results"][str(ckpt)]["frames"] == 4.0 and doc["evidence"] == "heatmaps"
    rc = cli_main(["eval", "--model", str(ckpt), "--config", str(config), "--scenes", "4", "--evidence", "keypoints",
                   "--json", str(out)])
    assert rc == 0 and json.loads(out.read_text())["evidence"] == "keypoints"
    assert cli_main(["eval", "--model", "no_such_model"]) == 2


@pytest.mark.skipif(not (DATA / "shelf" / "mmpose_subset").exists(), reason="Shelf test data not available")
def test_eval_command_on_shelf_format_detections(tmp_path, capsys):
    torch.manual_seed(0)
    ckpt = tmp_path / "shelf.safetensors"
    save_checkpoint(FasterVoxelPose(ModelConfig.shelf(cube_voxels=8)), ckpt)
    sub = DATA / "shelf" / "mmpose_subset"
    out = tmp_path / "shelf.json"
    rc = cli_main(["eval", "--model", str(ckpt), "--data", "shelf", "--actors-gt", str(sub / "actorsGT.mat"),
                   "--calibration", str(DATA / "shelf" / "calibration_shelf.json"),
                   "--predictions", str(sub / "pred_shelf_maskrcnn_hrnet_coco.pkl"), "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())["results"][str(ckpt)]
    assert res["frames"] == 3.0 and 0.0 <= res["pcp3d"] <= 1.0 and len(res["pcp_per_actor"]) == 4
    assert "pcp3d" in capsys.readouterr().out


@pytest.mark.skipif(not (DATA / "panoptic" / "160906_band1").exists(), reason="Panoptic test data not available")
def test_eval_command_on_panoptic_format_data(tmp_path):
    torch.manual_seed(0)
    ckpt = tmp_path / "pan.safetensors"
    save_checkpoint(FasterVoxelPose(ModelConfig.panoptic(cube_voxels=8)), ckpt)
    out = tmp_path / "pan.json"
    rc = cli_main(["eval", "--model", str(ckpt), "--data", "panoptic", "--root", str(DATA / "panoptic" / "160906_band1"),
                   "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())["results"][str(ckpt)]
    assert res["frames"] == 2.0 and res["ground_truth"] >= 2


def test_zoo_export_is_fp16_and_loads_back(tmp_path):
    model_cfg, _, _ = tiny_dataset(1)
    torch.manual_seed(0)
    model = FasterVoxelPose(model_cfg)
    for p in model.parameters():
        p.data.normal_(0, 0.1)
    ckpt = tmp_path / "m.safetensors"
    save_checkpoint(model, ckpt)
    path = zoo.export_model(ckpt, "shelf", extra={"metrics": {"pcp3d": 0.5}}, out_dir=tmp_path / "w")
    assert path.stat().st_size < 0.6 * ckpt.stat().st_size
    back = load_checkpoint(path)
    for k, v in model.state_dict().items():
        assert torch.allclose(back.state_dict()[k].float(), v.float(), rtol=1e-3, atol=1e-4), k
    meta = json.loads((tmp_path / "w" / "shelf.json").read_text())
    assert meta["extra"]["metrics"]["pcp3d"] == 0.5 and meta["extra"]["stored_dtype"] == "float16"
    with pytest.raises(ValueError, match="unknown model"):
        zoo.load_model("nope")


def test_zoo_main_records_what_the_run_started_from_down_to_the_shipped_model(tmp_path):
    if "shelf" not in zoo.available_models():
        pytest.skip("shelf weights not installed")
    model_cfg, _, _ = tiny_dataset(1)
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir()
    second.mkdir()
    save_checkpoint(FasterVoxelPose(model_cfg), first / "final.safetensors",
                    extra={"step": 7, "elapsed_s": 1.5, "training_config": {"model": {"init": "shelf"}}})
    save_checkpoint(FasterVoxelPose(model_cfg), second / "final.safetensors",
                    extra={"step": 3, "elapsed_s": 0.5,
                           "training_config": {"model": {"init": str(first / "final.safetensors")}}})
    assert cli_main(["ship", str(second), "shelf", "--out-dir", str(tmp_path / "w"), "--command", "continue"]) == 0
    extra = json.loads((tmp_path / "w" / "shelf.json").read_text())["extra"]
    shipped = zoo.model_info("shelf")["extra"]
    assert (extra["steps"], extra["training_seconds"], extra["command"]) == (3, 0.5, "continue")
    assert extra["init"]["from"] == str(first / "final.safetensors")
    assert (extra["init"]["steps"], extra["init"]["training_seconds"]) == (7, 1.5)
    # the shipped model's own record, with what it was trained from in turn (a continued model)
    expected = {"from": "shelf", "steps": shipped["steps"], "training_seconds": shipped["training_seconds"],
                "command": shipped["command"], "hardware": shipped["hardware"]}
    if "init" in shipped:
        expected["init"] = shipped["init"]
    assert extra["init"]["init"] == expected
    assert zoo.lineage(None) is None and zoo.lineage(str(tmp_path / "missing.safetensors")) is None


@pytest.mark.parametrize("name, skeleton, views", [("shelf", "coco17", 5), ("campus", "coco17", 3),
                                                   ("panoptic", "panoptic15", 5)])
def test_shipped_models_load_by_name(name, skeleton, views):
    if name not in zoo.available_models():
        pytest.skip(f"{name} weights not installed")
    model = zoo.load_model(name)
    assert model.config.skeleton == skeleton and not model.training
    rig = zoo.model_rig(name)
    assert len(rig) == views
    w, h = model.config.heatmap_geometry.heatmap_size
    with torch.no_grad():
        out = model(np.zeros((1, views, h, w, model.config.num_joints), np.float32), rig)
    assert out.poses.shape[-1] == 3
    info = zoo.model_info(name)
    assert "metrics" in info["extra"] and "training_config" in info["extra"]


def _run(folder: Path, model: FasterVoxelPose, init: str, step: int, seed: int) -> Path:
    folder.mkdir()
    save_checkpoint(model, folder / "final.safetensors",
                    extra={"step": step, "elapsed_s": step / 2, "training_config": {"seed": seed, "model": {"init": init}}})
    return folder


def test_average_is_the_mean_of_runs_from_the_same_weights_and_ships_with_its_members(tmp_path):
    model_cfg, _, _ = tiny_dataset(1)
    torch.manual_seed(0)
    members = [FasterVoxelPose(model_cfg) for _ in range(2)]
    for m in members:
        for name, t in m.state_dict().items():  # weights, BatchNorm statistics and counters all differ
            t.copy_(torch.randint_like(t, 0, 100) if "num_batches" in name else torch.rand_like(t))
    a = _run(tmp_path / "a", members[0], "start.safetensors", 4, 3)
    b = _run(tmp_path / "b", members[1], "start.safetensors", 6, 4)
    assert cli_main(["average", "--output", str(tmp_path / "soup"), str(a), str(b)]) == 0
    soup = load_checkpoint(tmp_path / "soup" / "final.safetensors")
    for key, value in soup.state_dict().items():
        pair = [m.state_dict()[key] for m in members]
        expected = (pair[0] + pair[1]) / 2 if value.is_floating_point() else torch.maximum(*pair)
        assert torch.allclose(value, expected, atol=1e-7), key
    extra = read_checkpoint_metadata(tmp_path / "soup" / "final.safetensors")["extra"]
    assert (extra["step"], extra["elapsed_s"]) == (10, 5.0)
    assert [(m["from"], m["steps"], m["seed"]) for m in extra["soup_of"]] == [
        (str((a / "final.safetensors").resolve()), 4, 3), (str((b / "final.safetensors").resolve()), 6, 4)]
    (a / "val.csv").write_text("step,pcp3d\n4,0.5\n")
    (a / "train.csv").write_text("step,total\n" + "".join(f"{i},1.0\n" for i in range(25)))
    # an eval JSON of several models: the shipped record takes the soup's entry
    metrics = tmp_path / "eval.json"
    metrics.write_text(json.dumps({"results": {str(a / "final.safetensors"): {"pcp3d": 0.1},
                                               str(tmp_path / "soup" / "final.safetensors"): {"pcp3d": 0.7}}}))
    assert cli_main(["ship", str(tmp_path / "soup"), "universal", "--out-dir", str(tmp_path / "w"),
                     "--metrics", str(metrics)]) == 0
    shipped = json.loads((tmp_path / "w" / "universal.json").read_text())["extra"]
    assert shipped["steps"] == 10 and len(shipped["soup_of"]) == 2 and shipped["metrics"]["pcp3d"] == 0.7
    others = tmp_path / "others.json"
    others.write_text(json.dumps({"results": {"p.safetensors": {}, "q.safetensors": {}}}))
    with pytest.raises(SystemExit, match="none of them"):
        cli_main(["ship", str(a), "universal", "--out-dir", str(tmp_path / "w2"), "--metrics", str(others)])
    assert shipped["learning_curve"]["members"][0]["val"] == [{"step": "4", "pcp3d": "0.5"}]
    assert [row["step"] for row in shipped["learning_curve"]["members"][0]["train"]] == ["0", "10", "20"]


def test_average_refuses_runs_it_cannot_average(tmp_path):
    model_cfg, _, _ = tiny_dataset(1)
    a = _run(tmp_path / "a", FasterVoxelPose(model_cfg), "start.safetensors", 4, 3)
    other_start = _run(tmp_path / "b", FasterVoxelPose(model_cfg), "elsewhere.safetensors", 4, 4)
    with pytest.raises(ValueError, match="only runs from the same weights"):
        average_runs([a, other_start], tmp_path / "soup")
    other_net = _run(tmp_path / "c", FasterVoxelPose(dataclasses.replace(model_cfg, cube_voxels=model_cfg.cube_voxels * 2)),
                     "start.safetensors", 4, 5)
    with pytest.raises(ValueError, match="another network"):
        average_runs([a, other_net], tmp_path / "soup")
    with pytest.raises(ValueError, match="at least two"):
        average_runs([a], tmp_path / "soup")
    (tmp_path / "d").mkdir()
    with pytest.raises(ValueError, match="no final.safetensors"):
        average_runs([a, tmp_path / "d"], tmp_path / "soup")


class OracleWithGhosts(Oracle):
    """The ground truth plus, in the next free slot, a copy of the first person moved 2.5 m away
    (where no one stands: a ghost of the detector)."""

    def forward(self, heatmaps, rig, proposal_gates=None):
        out = super().forward(heatmaps, rig, proposal_gates)
        for b in range(out.poses.shape[0]):
            n = int(out.valid[b].sum())
            if 0 < n < out.poses.shape[1]:
                out.poses[b, n] = out.poses[b, 0] + torch.tensor([2500.0, 2500.0, 0.0])
                out.roots[b, n] = out.roots[b, 0] + torch.tensor([2500.0, 2500.0, 0.0])
                out.valid[b, n] = True
                out.scores[b, n] = 2.0  # the best score: verification, not the ranking, must drop it
        return out


def test_three_stages_from_one_network_run():
    from fastervoxelpose.evaluation.heldout import evaluate_stages

    model_cfg, rig, ds = tiny_dataset()
    samples = [ds[i] for i in range(len(ds))]
    oracle = OracleWithGhosts(model_cfg, samples)
    stages = evaluate_stages(oracle, rig, batches(samples, 3))
    assert oracle.k == len(samples), "one network run for the three stages"
    assert set(stages) == {"none", "verify", "full"}
    assert stages["none"]["precision@500"] < 1.0 and stages["none"]["mpjpe@500"] == 0.0
    for stage in ("verify", "full"):
        assert stages[stage]["precision@500"] == 1.0, stage
        assert stages[stage]["recall@500"] > 0.8, stage
    assert stages["verify"]["mpjpe@500"] == 0.0  # verification keeps the network's joints
    assert 0.0 < stages["full"]["mpjpe@500"] < 60.0  # re-triangulated from noisy synthetic heatmaps
    with pytest.raises(ValueError, match="refine: expected one of"):
        evaluate_stages(oracle, rig, batches(samples, 3), stages=("best",))


class ShiftedOracle(Oracle):
    """The ground truth moved 40 mm along x: a network that knows who is where, not exactly."""

    def forward(self, heatmaps, rig, proposal_gates=None):
        out = super().forward(heatmaps, rig, proposal_gates)
        out.poses = out.poses + torch.tensor([40.0, 0.0, 0.0])
        return out


def test_refinement_reads_the_2d_people_with_keypoint_evidence():
    from fastervoxelpose.evaluation.heldout import evaluate_stages

    cfg = config_from_dict(TINY)
    model_cfg = build_model_config(cfg.model)
    rig = load_rig(cfg.data.rig)
    sources = load_pose_sources(cfg.data, "coco17").train
    errors = {}
    for keypoints in (False, True):
        ds = SceneDataset(sources, rig, model_cfg, cfg.data, seed=5, length=4, noise=False, keypoints=keypoints)
        samples = [ds[i] for i in range(len(ds))]
        if keypoints:
            s = samples[0]
            V, P, J = s["keypoint_scores"].shape
            assert V == len(rig) and J == 17 and s["keypoint_pixels"].shape == (V, P, J, 2)
            # clean: the 2D people are the true people's projections, where their images hold them
            seen = s["keypoint_scores"] > 0
            true = np.stack([rig[v].project(s["poses"][:s["num_people"]].reshape(-1, 3))[0] for v in range(V)])
            true = true.reshape(V, s["num_people"], J, 2)
            np.testing.assert_allclose(s["keypoint_pixels"][:, :s["num_people"]][seen[:, :s["num_people"]]],
                                       true[seen[:, :s["num_people"]]], atol=1e-2)  # float32 poses
        staged = evaluate_stages(ShiftedOracle(model_cfg, samples), rig, batches(samples, 2), ("none", "full"),
                                 pcp_head=None)
        assert staged["none"]["mpjpe@500"] == pytest.approx(40.0, abs=1e-3)
        errors[keypoints] = staged["full"]["mpjpe@500"]
    # exact 2D joints triangulate to the truth; the heatmaps' integer-pixel Gaussians do not
    assert errors[True] < 0.5 * errors[False] and errors[True] < 10.0, errors
