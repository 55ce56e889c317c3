"""Distributed data parallel training: 2 CPU processes under torchrun (gloo) compute what one
process computes with the same global batch; the per-rank sharding of the sample stream."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from fastervoxelpose.io.checkpoints import load_checkpoint
from fastervoxelpose.training import Trainer, config_from_dict
from fastervoxelpose.training.loop import distributed_from_env, rank_indices

REPO = Path(__file__).resolve().parents[2]

#: One person per scene (so every rank averages its losses over as many people as the others),
#: the joint network on ground-truth proposals, frozen BatchNorm statistics: then 2 x 1 scenes
#: per step are the same computation as 1 x 2, up to the order of floating-point sums.
CONFIG = {
    "name": "ddp",
    "seed": 0,
    "model": {"preset": "shelf", "overrides": {
        "space": {"size_mm": [4000.0, 4000.0, 2000.0], "center_mm": [450.0, -320.0, 800.0], "voxels": [16, 16, 8]},
        "heatmap_geometry": {"letterbox": [[1032, 776], [800, 608], [50, 38]]},
        "cube_voxels": 8, "max_people": 2}},
    "data": {"source": "synthetic", "rig": "builtin:shelf", "poses": "standing", "max_people": 1,
             "heatmap_sigma": 1.5},
    "optim": {"lr": 1.0e-3, "ground_truth_proposal_steps": 100, "freeze_batchnorm": True},
    "run": {"steps": 2, "batch_size": 2, "checkpoint_every": 1, "log_every": 1, "threads": 1, "device": "cpu",
            "precision": "fp32", "progress": "off"},
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_rank_indices_split_each_global_batch():
    both = [rank_indices(1, 3, 4, r, 2) for r in range(2)]
    assert both == [[4, 5, 8, 9], [6, 7, 10, 11]]
    assert sorted(both[0] + both[1]) == rank_indices(1, 3, 4)
    with pytest.raises(ValueError, match="run.batch_size: the global batch \\(3\\) must be divisible"):
        rank_indices(0, 1, 3, 0, 2)


def test_distributed_env(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert distributed_from_env() is None
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.delenv("RANK", raising=False)
    with pytest.raises(ValueError, match="torchrun"):
        distributed_from_env()
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    d = distributed_from_env()
    assert d is not None and d.rank == 1 and d.world_size == 2 and not d.is_main


def test_two_cpu_processes_match_one_with_the_same_global_batch(tmp_path):
    single = Trainer(config_from_dict({**CONFIG, "run": {**CONFIG["run"], "output_dir": str(tmp_path / "one")}}))
    start = {k: v.clone() for k, v in single.model.state_dict().items()}
    one = load_checkpoint(single.train().final_path).state_dict()

    path = tmp_path / "ddp.yaml"
    path.write_text(yaml.safe_dump(CONFIG))
    env = {**os.environ, "PYTHONPATH": str(REPO / "python") + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_addr=127.0.0.1",
           f"--master_port={free_port()}", "-m", "fastervoxelpose", "train", "--config", str(path),
           "--output", str(tmp_path / "two")]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-4000:]
    assert "rank 1 of 2 (gloo, cpu)" in done.stderr
    two = load_checkpoint(tmp_path / "two" / "final.safetensors").state_dict()
    # only rank 0 wrote: one log with one row per step, checkpoints at 1 and 2
    rows = (tmp_path / "two" / "train.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["1", "2"]
    assert sorted(p.name for p in (tmp_path / "two" / "checkpoints").glob("step-*")) == ["step-00000001",
                                                                                          "step-00000002"]
    # Tolerance: the weight difference, relative to how far training moved the weights, in the L2
    # norm over all trained tensors: <= 2 % (measured over 3 steps: 0.8 %), and <= 1e-3 in the mean absolute
    # value (3.4e-4). Not zero: Adam normalises each gradient element, so elements whose
    # gradient is float noise (e.g. the plane network's output bias, whose gradient through the
    # soft-argmax is zero up to cancellation residue: a softmax ignores a constant added to a
    # joint's whole map) take full-size steps in either direction; 0.02 % of the elements differ
    # by more than 1e-5. Step 1 alone agrees within 2e-7 everywhere.
    for k, w in one.items():
        if not w.is_floating_point():
            assert torch.equal(w, two[k]), k
    l2, mean = distance(two, one, start)
    assert l2 <= 0.02 and mean <= 1e-3, (l2, mean)
    # the measure can fail: one process with half the global batch (other samples) is far off
    half = Trainer(config_from_dict({**CONFIG, "run": {**CONFIG["run"], "batch_size": 1,
                                                       "output_dir": str(tmp_path / "half")}}))
    other = load_checkpoint(half.train().final_path).state_dict()
    assert distance(other, one, start)[0] > 0.2


def distance(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], start: dict[str, torch.Tensor]) -> tuple[float, float]:
    """|a - b| relative to |b - start| over the trained tensors: (L2 ratio, mean-absolute ratio)."""
    keys = [k for k in b if b[k].is_floating_point() and "running" not in k]
    diff = torch.cat([(a[k] - b[k]).flatten() for k in keys])
    change = torch.cat([(b[k] - start[k]).flatten() for k in keys])
    assert float(change.abs().max()) > 1e-4  # training moved the weights
    return float(diff.norm() / change.norm()), float(diff.abs().mean() / change.abs().mean())
