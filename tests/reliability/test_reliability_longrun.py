"""Reliability, long runs: the model over 10,000 synthetic frames (a tiny space and heatmaps so
that it takes seconds; batches of 200 frames; every frame's people written to JSONL) with bounded
memory and no slowdown. RSS is read at the start, after the warm-up block and at the end, and
every block of 1,000 frames is timed; run with ``-s`` to see the numbers (docs/RELIABILITY.md)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from fastervoxelpose import HeatmapGeometry, Space
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.io.results import JsonlWriter, read_jsonl
from fastervoxelpose.models import FasterVoxelPose

from conftest import random_rig

FRAMES = 10_000
BLOCK = 1_000
BATCH = 500
MiB = 1 << 20


def rss_bytes() -> int:
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * 4096


def test_ten_thousand_frames_with_bounded_memory_and_no_slowdown(tmp_path):
    config = ModelConfig(space=Space((3000.0, 3000.0, 2000.0), (0.0, 0.0, 900.0), (8, 8, 4)),
                         heatmap_geometry=HeatmapGeometry.resize((640, 480), (12, 10)), num_joints=3,
                         skeleton="toy3", root_joints=(0,), cube_voxels=4, max_people=2, min_score=0.0)
    torch.manual_seed(0)
    model = FasterVoxelPose(config).eval()
    rig = random_rig(np.random.default_rng(0), 2, np.array([0.0, 0.0, 900.0]))
    rng = np.random.default_rng(1)
    out = tmp_path / "poses.jsonl"
    rss = {"start": rss_bytes()}
    block_s: list[float] = []
    people = 0
    with JsonlWriter(out) as writer, torch.no_grad():
        t0 = time.perf_counter()
        for first in range(0, FRAMES, BATCH):
            heatmaps = rng.uniform(0, 1, (BATCH, 2, 10, 12, 3)).astype(np.float32)  # new frames every batch
            result = model(heatmaps, rig)
            valid, scores, poses = result.valid.numpy(), result.scores.numpy(), result.poses.numpy()
            for b in range(BATCH):
                keep = np.flatnonzero(valid[b])
                people += len(keep)
                writer.write({"frame": first + b, "people": [
                    {"score": round(float(scores[b, k]), 4), "joints": poses[b, k].round(1).tolist()} for k in keep]})
            if (first + BATCH) % BLOCK == 0:
                now = time.perf_counter()
                block_s.append(now - t0)
                t0 = now
                if len(block_s) == 1:
                    rss["after warm-up"] = rss_bytes()
    rss["end"] = rss_bytes()
    lines = read_jsonl(out)
    assert len(lines) == FRAMES and lines[-1]["frame"] == FRAMES - 1 and people > 0
    print("\nRSS MiB:", {k: round(v / MiB, 1) for k, v in rss.items()})
    print("seconds per 1000 frames:", [round(s, 2) for s in block_s])
    # Bounded memory: nothing accumulates per frame after the warm-up (10,000 frames of growth
    # by even 2 KiB each would be 20 MiB).
    assert rss["end"] - rss["after warm-up"] < 12 * MiB, rss
    # No slowdown: the last blocks are not slower than the first ones after the warm-up (2x
    # tolerance for a busy shared machine).
    steady = block_s[1:]
    assert np.mean(steady[-3:]) < 2.0 * np.mean(steady[:3]), block_s
