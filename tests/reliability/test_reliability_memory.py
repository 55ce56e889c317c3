"""Reliability, memory guard: a request whose sampling table, volume or planes would exceed the
configured limit fails before it allocates (the process's peak RSS does not move) and says how
much it needed; absurd voxel counts whose byte count overflows 64 bits fail the same way."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from fastervoxelpose import HeatmapGeometry, Space, VolumeBuilder, _core
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose

from conftest import random_rig

MiB = 1 << 20


def peak_rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmHWM in /proc/self/status")


def reset_peak_rss() -> None:
    Path("/proc/self/clear_refs").write_text("5")


@pytest.fixture
def measured():
    """Runs a call that must fail with the memory message; returns (needed MiB, peak RSS growth)."""
    if not Path("/proc/self/clear_refs").exists():
        pytest.skip("needs Linux /proc to measure the peak RSS")

    def run(call) -> tuple[float, int]:  # type: ignore[no-untyped-def]
        reset_peak_rss()
        before = peak_rss_bytes()
        with pytest.raises(ValueError, match=r"memory_limit_bytes: .* needs [0-9.]+ MiB, over the limit") as info:
            call()
        needed = float(re.search(r"needs ([0-9.]+) MiB", str(info.value)).group(1))  # type: ignore[union-attr]
        return needed, peak_rss_bytes() - before

    return run


@pytest.fixture(scope="module")
def rig():
    return random_rig(np.random.default_rng(2), 4, np.array([0.0, 0.0, 900.0]))


GEOMETRY = HeatmapGeometry.resize((640, 480), (40, 30))


@pytest.mark.parametrize("backend", ["rust", "torch"])
def test_over_the_limit_requests_fail_before_allocating(rig, measured, backend):
    big = Space((8000, 8000, 2000), (0, 0, 900), (400, 400, 100))  # 16M voxels: GiBs of table
    needed, grown = measured(lambda: VolumeBuilder(rig, big, GEOMETRY, backend=backend, memory_limit_bytes=64 * MiB))
    assert needed > 64 * 10 and grown < 16 * MiB, (needed, grown)

    space = Space((4000, 4000, 2000), (0, 0, 900), (100, 100, 40))  # 400k voxels
    limit = 96 * MiB if backend == "rust" else 32 * MiB
    vb = VolumeBuilder(rig, space, GEOMETRY, backend=backend, memory_limit_bytes=limit)
    heatmaps = np.random.default_rng(0).uniform(0, 1, (4, 30, 40, 100)).astype(np.float32)
    needed, grown = measured(lambda: vb.volume(heatmaps))  # 100 joints x 400k voxels x 4 B = 153 MiB
    assert needed == pytest.approx(100 * 400_000 * 4 / MiB, rel=1e-3) and grown < 16 * MiB, (needed, grown)
    needed, grown = measured(lambda: vb.person_planes(heatmaps, np.zeros((40, 3)), np.ones((40, 2)),
                                                      cube_voxels=128))
    assert needed == pytest.approx(40 * 3 * 100 * 128 * 128 * 4 / MiB, rel=1e-3) and grown < 16 * MiB


@pytest.mark.parametrize("voxels", [(2 ** 21, 2 ** 21, 2 ** 22), (2 ** 32, 2 ** 32, 2), (2 ** 62, 2, 2)])
@pytest.mark.parametrize("backend", ["rust", "torch"])
def test_voxel_counts_that_overflow_64_bits_fail_the_memory_check(rig, measured, voxels, backend):
    space = Space((1000, 1000, 1000), (0, 0, 0), voxels)
    assert space.num_voxels == voxels[0] * voxels[1] * voxels[2]  # exact, not wrapped
    needed, grown = measured(lambda: VolumeBuilder(rig, space, GEOMETRY, backend=backend))
    assert needed > 2 ** 44 and grown < 16 * MiB


def test_the_raw_core_rejects_overflowing_voxel_counts(rig):
    core_rig = VolumeBuilder(rig, Space((1000, 1000, 1000), (0, 0, 0), (2, 2, 2)), GEOMETRY)._core_rig
    with pytest.raises(ValueError, match=r"space.voxels: expected at most 2\^32 voxels"):
        _core.SamplingTable(core_rig, (1000.0, 1000.0, 1000.0), (0.0, 0.0, 0.0), (2 ** 32, 2 ** 32, 2), "mean", 1 << 30)
    with pytest.raises(ValueError, match="memory limit"):
        _core.SamplingTable(core_rig, (1000.0, 1000.0, 1000.0), (0.0, 0.0, 0.0), (2 ** 15, 2 ** 15, 4), "mean", 1 << 30)


def test_the_model_fails_before_allocating_a_table_over_the_default_limit(rig, measured):
    config = ModelConfig(space=Space((8000.0, 8000.0, 2000.0), (0.0, 0.0, 900.0), (800, 800, 200)),
                         heatmap_geometry=GEOMETRY, num_joints=3, skeleton="toy3", root_joints=(0,), cube_voxels=4,
                         max_people=2)
    model = FasterVoxelPose(config).eval()
    heatmaps = np.zeros((1, 4, 30, 40, 3), np.float32)

    def forward() -> None:
        with torch.no_grad():
            model(heatmaps, rig)

    needed, grown = measured(forward)  # 128M voxels x (4 views x 20 B + 5 B) = 10 GiB > the 2 GiB default
    assert needed == pytest.approx(800 * 800 * 200 * 85 / MiB, rel=1e-3) and grown < 16 * MiB


def test_the_python_table_bytes_match_the_cores():
    """VolumeBuilder's exact-integer pre-check uses the core's formula (kept in step here)."""
    from fastervoxelpose.volume import _TAP_BYTES
    for voxels, views in (((80, 80, 20), 5), ((7, 9, 3), 1), ((200, 100, 50), 31)):
        assert _core.required_table_bytes(voxels, views) == voxels[0] * voxels[1] * voxels[2] * (views * _TAP_BYTES + 5)
