"""Training: configs, determinism, atomic checkpoints, exact resume after SIGKILL, falling
validation error, the CPU bf16 path and the CLI. Tiny spaces and cubes keep it fast."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from fastervoxelpose.io.checkpoints import load_checkpoint
from fastervoxelpose.cli import main as cli_main
from fastervoxelpose.training import Trainer, config_from_dict, latest_checkpoint, learning_rate, load_config
from fastervoxelpose.training.checkpointing import list_checkpoints

REPO = Path(__file__).resolve().parents[2]

TINY = {
    "name": "tiny",
    "seed": 0,
    "model": {"preset": "shelf", "overrides": {
        "space": {"size_mm": [4000.0, 4000.0, 2000.0], "center_mm": [450.0, -320.0, 800.0], "voxels": [16, 16, 8]},
        "heatmap_geometry": {"letterbox": [[1032, 776], [800, 608], [50, 38]]},
        "cube_voxels": 8, "max_people": 3}},
    "data": {"source": "synthetic", "rig": "builtin:shelf", "poses": "standing", "max_people": 2,
             "heatmap_sigma": 1.5},
    "optim": {"lr": 1.0e-3, "ground_truth_proposal_steps": 4},
    "run": {"steps": 8, "batch_size": 2, "checkpoint_every": 4, "log_every": 2, "threads": 1,
            "precision": "fp32", "progress": "off"},
}


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    """The trainer sets torch's process-wide thread count (run.threads); give it back."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def write_config(tmp_path: Path, name: str = "tiny.yaml", **sections) -> Path:
    doc = yaml.safe_load(yaml.safe_dump(TINY))
    for sec, values in sections.items():
        if isinstance(values, dict):
            doc.setdefault(sec, {}).update(values)
        else:
            doc[sec] = values
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path).state_dict()


def assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_config_errors_name_the_file_and_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**TINY, "run": {**TINY["run"], "stepz": 3}}))
    with pytest.raises(ValueError, match=r"bad.yaml: run: unknown keys \['stepz'\]"):
        load_config(bad)
    bad.write_text(yaml.safe_dump({**TINY, "optim": {"schedule": "linear"}}))
    with pytest.raises(ValueError, match="optim.schedule"):
        load_config(bad)
    with pytest.raises(ValueError, match="data.mocap"):
        config_from_dict({"data": {"poses": "mocap"}})
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "missing.yaml")
    cfg = load_config(write_config(tmp_path), {"run.steps": 3, "run.output_dir": "out"})
    assert cfg.run.steps == 3 and cfg.run.output_dir == str(tmp_path / "out")  # relative to the config file
    # YAML 1.1 reads 1e-3 (no dot) as text: a float field takes it as the number it is
    from fastervoxelpose.cli.train import parse_overrides
    overrides = parse_overrides(["optim.lr=4e-4", "loss.sigma_mm=2E2"])
    assert overrides["optim.lr"] == "4e-4"
    cfg = load_config(write_config(tmp_path), overrides)
    assert cfg.optim.lr == 4e-4 and cfg.loss.sigma_mm == 200.0
    with pytest.raises(ValueError, match="optim.lr: expected a number, got 'fast'"):
        load_config(write_config(tmp_path), {"optim.lr": "fast"})


def test_learning_rate_schedules():
    cfg = config_from_dict({**TINY, "optim": {"lr": 1.0, "schedule": "cosine", "warmup_steps": 4,
                                              "min_lr_ratio": 0.0}, "run": {"steps": 104}})
    assert [learning_rate(s, cfg) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    assert learning_rate(54, cfg) == pytest.approx(0.5)
    assert learning_rate(103, cfg) == pytest.approx(0.0, abs=1e-3)
    const = config_from_dict({**TINY, "optim": {"lr": 0.1}})
    assert learning_rate(7, const) == 0.1


def test_deterministic_with_a_seed(tmp_path):
    runs = []
    for i, seed in enumerate((0, 0, 1)):
        cfg = load_config(write_config(tmp_path, seed=seed), {"run.output_dir": str(tmp_path / f"r{i}"),
                                                              "run.steps": 4})
        runs.append(weights(Trainer(cfg).train().final_path))
    assert_same(runs[0], runs[1])
    assert any(not torch.equal(runs[0][k], runs[2][k]) for k in runs[0])


def test_checkpoints_are_atomic_and_pruned(tmp_path):
    cfg = load_config(write_config(tmp_path), {"run.output_dir": str(tmp_path / "run"), "run.steps": 8,
                                               "run.checkpoint_every": 2, "run.keep_checkpoints": 2})
    stale = tmp_path / "run" / "checkpoints" / "step-00000010.tmp-1"
    stale.mkdir(parents=True)
    Trainer(cfg).train()
    assert [s for s, _ in list_checkpoints(tmp_path / "run")] == [6, 8]
    assert not stale.exists()
    folder = latest_checkpoint(tmp_path / "run")
    assert sorted(p.name for p in folder.iterdir()) == ["meta.json", "model.safetensors", "optimizer.pt"]
    assert load_checkpoint(folder / "model.safetensors").config.cube_voxels == 8  # loadable on its own


def test_resume_after_sigkill_gives_the_uninterrupted_weights(tmp_path):
    steps = 24
    config = write_config(tmp_path, run={"steps": steps, "checkpoint_every": 4})
    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(REPO / "python") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "fastervoxelpose", "train", "--config", str(config),
                             "--output", str(killed)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    try:
        while not list_checkpoints(killed):
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:] if proc.stderr else ""
            assert time.time() < deadline, "no checkpoint within 60 s"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    done = list_checkpoints(killed)[-1][0]
    assert done < steps and not (killed / "final.safetensors").exists()
    resumed = Trainer(load_config(config, {"run.output_dir": str(killed)})).train(resume=True)
    straight = Trainer(load_config(config, {"run.output_dir": str(tmp_path / "straight")})).train()
    assert_same(weights(resumed.final_path), weights(straight.final_path))
    rows = (killed / "train.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(2, steps + 1, 2))  # no duplicated rows


def test_short_run_validation_error_falls(tmp_path):
    cfg = load_config(write_config(tmp_path, optim={"lr": 3.0e-3}, run={
        "steps": 30, "val_every": 30, "val_scenes": 4, "checkpoint_every": 30, "log_every": 10,
        "output_dir": str(tmp_path / "val")}))
    cfg.model.overrides["train_proposals"] = "ground_truth"
    result = Trainer(cfg).train()
    first, last = result.validation[0]["val_joint_l1_mm"], result.validation[-1]["val_joint_l1_mm"]
    assert last < 0.8 * first, (first, last)
    assert (tmp_path / "val" / "val.csv").read_text().count("\n") == 3


@pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="needs oneDNN for bf16")
def test_cpu_bf16_channels_last_path_and_cli(tmp_path, capsys):
    config = write_config(tmp_path, run={"precision": "bf16", "steps": 2})
    rc = cli_main(["train", "--config", str(config), "--output", str(tmp_path / "bf16"), "--set", "run.log_every=1"])
    assert rc == 0 and "final weights" in capsys.readouterr().out
    assert (tmp_path / "bf16" / "final.safetensors").exists()
    assert (tmp_path / "bf16" / "train.csv").read_text().count("\n") == 3
    assert cli_main(["train", "--config", str(config), "--set", "run.steps=0"]) == 2  # a clear error, exit 2


@pytest.mark.parametrize("name", ["shelf", "campus", "panoptic", "shelf_cuda"])
def test_shipped_configs_parse(name):
    cfg = load_config(REPO / "configs" / f"{name}.yaml")
    model = cfg.model.preset
    assert cfg.name == name and model == name.split("_")[0]
    assert Path(cfg.data.mocap).name == "mocap_cmu" and cfg.data.holdout_trials == ["131_03"]


MOCAP = REPO.parent / "shared" / "data" / "mocap_cmu"


@pytest.mark.skipif(not MOCAP.exists(), reason="mocap data not available")
def test_cuda_config_runs_a_few_steps_on_cpu(tmp_path):
    """The GPU config (64^3 cubes, loader workers) on the CPU for 2 steps of 1 scene."""
    cfg = load_config(REPO / "configs" / "shelf_cuda.yaml", {
        "run.device": "cpu", "run.steps": 2, "run.batch_size": 1, "run.val_every": 0, "run.progress": "off",
        "run.output_dir": str(tmp_path / "cuda"), "data.workers": 2, "data.max_people": 2, "data.pool_size": 64,
        "run.threads": 1})
    result = Trainer(cfg).train()
    assert result.steps == 2 and load_checkpoint(result.final_path).config.cube_voxels == 64


PANOPTIC = REPO.parent / "shared" / "data" / "panoptic"


@pytest.mark.skipif(not (PANOPTIC / "160906_band1").exists(), reason="Panoptic test data not available")
def test_trains_on_panoptic_sequences(tmp_path):
    doc = {"name": "pan", "model": {"preset": "panoptic", "overrides": {
        "space": {"size_mm": [8000.0, 8000.0, 2000.0], "center_mm": [0.0, -500.0, 800.0], "voxels": [16, 16, 8]},
        "heatmap_geometry": {"letterbox": [[1920, 1080], [960, 512], [60, 32]]}, "cube_voxels": 8}},
        "data": {"source": "panoptic", "panoptic_sequences": [str(PANOPTIC / "160906_band1"),
                                                              str(PANOPTIC / "160906_band2")],
                 "panoptic_interval": 1, "heatmap_sigma": 1.0},
        "run": {"steps": 3, "batch_size": 2, "threads": 1, "precision": "fp32", "progress": "off",
                "checkpoint_every": 3, "output_dir": str(tmp_path / "pan")}}
    trainer = Trainer(config_from_dict(doc))
    assert len(trainer.rig) == 5 and len(trainer.train_set.items) == 4
    sample = trainer.train_set[0]
    assert sample["heatmaps"].shape == (5, 32, 60, 15) and sample["num_people"] >= 1
    assert sample["visibility"].max() > 0.1  # the Panoptic confidences weight the joint loss
    result = trainer.train()
    assert result.steps == 3 and all(math.isfinite(v) for v in result.last_losses.values())
