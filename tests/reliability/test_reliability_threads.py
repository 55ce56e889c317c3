"""Reliability, concurrency: the volume builders and the model in eval mode may be shared by
threads (the contract is in docs/RELIABILITY.md). Four threads calling at once give results
identical, bit for bit, to the same calls made one after another."""

from __future__ import annotations

import threading
from typing import Any, Callable

import numpy as np
import pytest
import torch

from fastervoxelpose import HeatmapGeometry, Space, VolumeBuilder
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose

from conftest import random_rig

THREADS = 4
ROUNDS = 3


def run_concurrently(work: Callable[[int], Any]) -> list[Any]:
    """``work(i)`` for i in 0..THREADS-1, all released at once by a barrier; re-raises errors."""
    barrier = threading.Barrier(THREADS)
    results: list[Any] = [None] * THREADS
    errors: list[BaseException] = []

    def body(i: int) -> None:
        try:
            barrier.wait()
            results[i] = work(i)
        except BaseException as exc:  # noqa: BLE001 (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=body, args=(i,)) for i in range(THREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not any(t.is_alive() for t in threads), "a thread hung"
    if errors:
        raise errors[0]
    return results


def as_numpy(x: Any) -> np.ndarray:
    return x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(21)
    rig = random_rig(rng, 3, np.array([0.0, 0.0, 900.0]))
    geometry = HeatmapGeometry.resize((640, 480), (48, 36))
    space = Space((4000, 4000, 2000), (0, 0, 900), (24, 24, 12))
    frames = [rng.uniform(0, 1, (3, 36, 48, 5)).astype(np.float32) for _ in range(THREADS)]
    return rig, geometry, space, frames


def kernels(vb: VolumeBuilder, heatmaps: np.ndarray) -> list[np.ndarray]:
    planes = vb.person_planes(heatmaps, [[0, 0, 900], [500, -300, 1000]], [[800, 800], [600, 900]], cube_voxels=16)
    return [as_numpy(vb.volume(heatmaps)), as_numpy(vb.bev(heatmaps)),
            as_numpy(vb.columns(heatmaps, [[3, 4], [12, 12], [23, 0]])), as_numpy(planes.planes)]


@pytest.mark.parametrize("backend", ["rust", "torch"])
def test_one_builder_shared_by_four_threads_gives_the_serial_results(scene, backend):
    rig, geometry, space, frames = scene
    vb = VolumeBuilder(rig, space, geometry, backend=backend)
    inputs = frames if backend == "rust" else [torch.from_numpy(f) for f in frames]
    serial = [kernels(vb, inputs[i]) for i in range(THREADS)]
    concurrent = run_concurrently(lambda i: [kernels(vb, inputs[i]) for _ in range(ROUNDS)])
    for i, rounds in enumerate(concurrent):
        for result in rounds:
            for got, want in zip(result, serial[i]):
                assert np.array_equal(got, want), (backend, i)


def test_builders_constructed_concurrently_are_identical(scene):
    rig, geometry, space, frames = scene
    serial = VolumeBuilder(rig, space, geometry)
    built = run_concurrently(lambda i: VolumeBuilder(rig, space, geometry))
    assert all(b.table_nbytes == serial.table_nbytes for b in built)
    want = serial.bev(frames[0])
    assert all(np.array_equal(b.bev(frames[0]), want) for b in built)


def test_one_model_shared_by_four_threads_gives_the_serial_results(scene):
    rig, geometry, _, frames = scene
    rig2 = random_rig(np.random.default_rng(22), 3, np.array([0.0, 0.0, 900.0]))
    config = ModelConfig(space=Space((4000.0, 4000.0, 2000.0), (0.0, 0.0, 900.0), (16, 16, 8)),
                         heatmap_geometry=geometry, num_joints=5, skeleton="toy5", root_joints=(0,), cube_voxels=8,
                         max_people=3, min_score=0.0)
    torch.manual_seed(0)
    model = FasterVoxelPose(config).eval()
    rigs = [rig, rig2, rig, rig2]  # two rigs: the per-rig builder cache is filled concurrently

    def infer(i: int) -> list[torch.Tensor]:
        with torch.no_grad():  # grad mode is per thread: each thread turns it off itself
            out = model(frames[i][None], rigs[i])
        return [out.poses, out.scores, out.roots, out.boxes, out.joint_confidence]

    fresh = FasterVoxelPose(config).eval()
    fresh.load_state_dict(model.state_dict())
    concurrent = run_concurrently(lambda i: [infer(i) for _ in range(ROUNDS)])  # model's cache starts empty
    model, cold = fresh, model
    serial = [infer(i) for i in range(THREADS)]
    assert len(cold._builders) == 2
    for i, rounds in enumerate(concurrent):
        for result in rounds:
            for got, want in zip(result, serial[i]):
                assert torch.equal(got, want), i
