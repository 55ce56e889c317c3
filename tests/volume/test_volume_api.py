"""The volume API's contract: clear errors for bad input, memory limits, no panics across the
Rust boundary, the GIL released during kernels, and an honest type stub."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from fastervoxelpose import HeatmapGeometry, Space, VolumeBuilder, _core
from fastervoxelpose.volume import PersonPlanes

from conftest import random_rig


@pytest.fixture
def setup(rng):
    rig = random_rig(rng, 3, np.array([0.0, 0.0, 900.0]))
    geometry = HeatmapGeometry.resize((640, 480), (40, 30))
    space = Space((4000, 4000, 2000), (0, 0, 900), (10, 12, 6))
    heatmaps = rng.uniform(0, 1, (3, 30, 40, 5)).astype(np.float32)
    return rig, geometry, space, heatmaps


@pytest.mark.parametrize("backend", ["rust", "torch"])
def test_bad_heatmaps_name_the_argument_expected_and_actual(setup, backend):
    rig, geometry, space, heatmaps = setup
    vb = VolumeBuilder(rig, space, geometry, backend=backend)
    cases = [
        (heatmaps[:2], r"heatmaps: expected 3 views .* got shape \(2, 30, 40, 5\)"),
        (heatmaps[:, :, :39], r"heatmaps: expected \(V=3, H=30, W=40, J\) or .* got shape \(3, 30, 39, 5\)"),
        (heatmaps[0], r"heatmaps: expected 4 dimensions"),
        (heatmaps.astype(np.int32), r"heatmaps: expected float32 \(float16, bfloat16 and float64 are converted\) "
                                    r"values, got int32"),
        (heatmaps.tolist(), r"heatmaps: expected a numpy array or torch tensor, got list"),
        (np.zeros((3, 30, 40, 0), np.float32), r"heatmaps: expected"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            vb.bev(bad)
    for value in (np.nan, np.inf, -np.inf):
        poisoned = np.ones_like(heatmaps)
        poisoned[:, 10:20, 10:30] = value  # the middle of every heatmap is sampled
        with pytest.raises(ValueError, match="heatmaps: expected finite values"):
            vb.bev(poisoned)
        with pytest.raises(ValueError, match="heatmaps: expected finite values"):
            vb.person_planes(poisoned, [[0, 0, 900]], [[2000, 2000]], cube_voxels=8)


def test_ambiguous_layout_requires_an_explicit_choice(rng):
    rig = random_rig(rng, 2, np.array([0.0, 0.0, 900.0]))
    vb = VolumeBuilder(rig, Space((4000, 4000, 2000), (0, 0, 900), (4, 4, 4)), HeatmapGeometry.resize((640, 480), (8, 8)))
    square = np.zeros((2, 8, 8, 8), np.float32)
    with pytest.raises(ValueError, match="ambiguous"):
        vb.bev(square)
    assert vb.bev(square, layout="channel_last").shape == (8, 4, 4)
    with pytest.raises(ValueError, match="layout: expected"):
        vb.bev(square, layout="nhwc")


def test_bad_cells_proposals_and_sizes(setup):
    rig, geometry, space, heatmaps = setup
    vb = VolumeBuilder(rig, space, geometry)
    with pytest.raises(ValueError, match=r"cells\[1\]: expected 0 <= ix < 10 and 0 <= iy < 12, got \(10, 0\)"):
        vb.columns(heatmaps, [[0, 0], [10, 0]])
    with pytest.raises(ValueError, match="cells: expected integer"):
        vb.columns(heatmaps, [[0.5, 0.0]])
    with pytest.raises(ValueError, match=r"cells: expected shape \(N, 2\)"):
        vb.columns(heatmaps, [[0, 0, 0]])
    assert vb.columns(heatmaps, np.zeros((0, 2), np.int64)).shape == (0, 5, 6)
    with pytest.raises(ValueError, match=r"centres: expected shape \(N, 3\)"):
        vb.person_planes(heatmaps, [[0, 0]], [[1, 1]])
    with pytest.raises(ValueError, match="centres: expected finite"):
        vb.person_planes(heatmaps, [[0, 0, np.nan]], [[1, 1]])
    with pytest.raises(ValueError, match="box_sizes: expected one box per centre"):
        vb.person_planes(heatmaps, [[0, 0, 0]], [[1, 1], [1, 1]])
    with pytest.raises(ValueError, match="box_sizes: expected widths and depths >= 0"):
        vb.person_planes(heatmaps, [[0, 0, 0]], [[-1, 1]])
    with pytest.raises(ValueError, match="cube_size_mm"):
        vb.person_planes(heatmaps, [[0, 0, 0]], [[1, 1]], cube_size_mm=0)
    with pytest.raises(ValueError, match="cube_voxels"):
        vb.person_planes(heatmaps, [[0, 0, 0]], [[1, 1]], cube_voxels=1)
    empty = vb.person_planes(heatmaps, np.zeros((0, 3)), np.zeros((0, 2)), cube_voxels=8)
    assert isinstance(empty, PersonPlanes) and empty.planes.shape == (0, 3, 5, 8, 8)
    far = vb.person_planes(heatmaps, [[1e5, 0, 900]], [[800, 800]], cube_voxels=8, clip_to_space=True)
    assert far.planes.max() == 0.0  # outside the space: nothing kept


def test_bad_construction_arguments(setup):
    rig, geometry, space, _ = setup
    with pytest.raises(ValueError, match="size_mm: expected three sizes > 0"):
        Space((0, 1, 1), (0, 0, 0), (4, 4, 4))
    with pytest.raises(ValueError, match="voxels: expected three integers >= 2"):
        Space((1, 1, 1), (0, 0, 0), (4, 1, 4))
    with pytest.raises(ValueError, match="heatmap_size"):
        HeatmapGeometry((640, 480), (1, 30), np.eye(2, 3))
    with pytest.raises(ValueError, match="aggregation: expected 'mean' or 'visible'"):
        VolumeBuilder(rig, space, geometry, aggregation="max")
    with pytest.raises(ValueError, match="backend"):
        VolumeBuilder(rig, space, geometry, backend="cuda")
    with pytest.raises(ValueError, match="geometry: expected one HeatmapGeometry or 3"):
        VolumeBuilder(rig, space, [geometry] * 2)
    with pytest.raises(ValueError, match=r"geometry\[0\].image_size: expected camera cam0's image size"):
        VolumeBuilder(rig, space, HeatmapGeometry.resize((1280, 720), (40, 30)))
    with pytest.raises(ValueError, match="rig: expected a CameraRig"):
        VolumeBuilder([rig[0]], space, geometry)


@pytest.mark.parametrize("backend", ["rust", "torch"])
def test_memory_limit_fails_before_allocating_and_says_how_much(setup, backend):
    rig, geometry, _, heatmaps = setup
    big = Space((16000, 16000, 2000), (0, 0, 900), (1600, 1600, 200))  # 512M voxels
    with pytest.raises(ValueError, match=r"needs [0-9.]+ MiB, over the (memory )?limit of 1024.0 MiB"):
        VolumeBuilder(rig, big, geometry, backend=backend, memory_limit_bytes=1 << 30)
    small = Space((4000, 4000, 2000), (0, 0, 900), (10, 12, 6))
    vb = VolumeBuilder(rig, small, geometry, backend=backend, memory_limit_bytes=1 << 20)
    with pytest.raises(ValueError, match="planes of 100 cubes needs"):
        vb.person_planes(heatmaps, np.zeros((100, 3)), np.ones((100, 2)), cube_voxels=64)
    assert _core.required_table_bytes((1600, 1600, 200), 3) > 1 << 30


def test_the_core_raises_instead_of_panicking_on_raw_bad_input():
    good_camera = np.concatenate([np.eye(3).ravel(), [0, 0, -5000], [500, 500, 320, 240], np.zeros(5)])
    sizes, affines = np.array([[640, 480]], np.int64), np.array([[[0.1, 0, 0], [0, 0.1, 0]]])
    bad_calls = [
        lambda: _core.Rig(np.zeros((1, 20)), sizes, affines, (64, 48)),
        lambda: _core.Rig(np.zeros((0, 21)), np.zeros((0, 2), np.int64), np.zeros((0, 2, 3)), (64, 48)),
        lambda: _core.Rig(good_camera[None] * 0, sizes, affines, (64, 48)),  # fx = 0, R = 0
        lambda: _core.Rig(good_camera[None], sizes, affines, (1, 48)),
        lambda: _core.Rig(good_camera[None], np.array([[0, 480]], np.int64), affines, (64, 48)),
        lambda: _core.Rig(good_camera[None], sizes, affines * np.nan, (64, 48)),
        lambda: _core.Rig(good_camera[None], sizes[:, :1].copy(), affines, (64, 48)),
        lambda: _core.Rig(good_camera[None, ::2].copy(), sizes, affines, (64, 48)),
        lambda: _core.project_points(good_camera[:5].copy(), np.zeros((3, 3))),
        lambda: _core.project_points(good_camera, np.zeros((3, 2))),
    ]
    rig = _core.Rig(good_camera[None], sizes, affines, (64, 48))
    table = _core.SamplingTable(rig, (1000, 1000, 1000), (0, 0, 0), (4, 4, 4), "mean", 1 << 30)
    heatmaps = _core.Heatmaps(rig, np.zeros((1, 48, 64, 3), np.float32), True, 1 << 30)
    bad_calls += [
        lambda: _core.Heatmaps(rig, np.zeros((2, 48, 64, 3), np.float32), True, 1 << 30),
        lambda: _core.Heatmaps(rig, np.zeros((1, 48, 64, 0), np.float32), True, 1 << 30),
        lambda: _core.Heatmaps(rig, np.zeros((1, 64, 48, 3), np.float32), True, 1 << 30),
        lambda: _core.Heatmaps(rig, np.zeros((1, 48, 64, 3), np.float32), False, 1 << 30),
        lambda: _core.Heatmaps(rig, np.zeros((1, 48, 64, 6), np.float32)[..., ::2], True, 1 << 30),
        lambda: _core.Heatmaps(rig, np.full((1, 48, 64, 3), np.nan, np.float32), True, 1 << 30),
        lambda: _core.Heatmaps(rig, np.zeros((1, 48, 64, 3), np.float32), True, 100),
        lambda: _core.SamplingTable(rig, (1000, 1000, -1), (0, 0, 0), (4, 4, 4), "mean", 1 << 30),
        lambda: _core.SamplingTable(rig, (1000, 1000, 1000), (0, 0, 0), (4, 4, 1), "mean", 1 << 30),
        lambda: _core.SamplingTable(rig, (1000, 1000, 1000), (0, 0, 0), (4, 4, 4), "median", 1 << 30),
        lambda: _core.SamplingTable(rig, (1000, 1000, 1000), (0, 0, 0), (4, 4, 4), "mean", 10),
        lambda: table.columns(heatmaps, np.array([[4, 0]], np.int64)),
        lambda: table.columns(heatmaps, np.array([[-1, 0]], np.int64)),
        lambda: _core.person_planes(rig, heatmaps, np.zeros((1, 3)), np.zeros((1, 2)), 0.0, 8, "mean", None, 1 << 30),
        lambda: _core.person_planes(rig, heatmaps, np.zeros((1, 3)), np.zeros((1, 2)), 1e3, 1, "mean", None, 1 << 30),
        lambda: _core.person_planes(rig, heatmaps, np.zeros((1, 3)), -np.ones((1, 2)), 1e3, 8, "mean", None, 1 << 30),
        lambda: _core.person_planes(rig, heatmaps, np.full((1, 3), np.inf), np.ones((1, 2)), 1e3, 8, "mean", None,
                                    1 << 30),
        lambda: _core.person_planes(rig, heatmaps, np.zeros((2, 3)), np.ones((1, 2)), 1e3, 8, "mean", None, 1 << 30),
        lambda: _core.person_planes(rig, heatmaps, np.zeros((1, 3)), np.ones((1, 2)), 1e3, 8, "mean",
                                    np.zeros((1, 3)), 1 << 30),
        lambda: _core.person_planes(rig, heatmaps, np.zeros((1, 3)), np.ones((1, 2)), 1e3, 64, "mean", None, 100),
    ]
    for call in bad_calls:
        with pytest.raises((ValueError, TypeError)) as info:
            call()
        assert ":" in str(info.value)  # "argument: what was expected, what came"


def test_another_python_thread_runs_while_a_kernel_runs(rng):
    rig = random_rig(rng, 6, np.array([0.0, 0.0, 900.0]))
    geometry = HeatmapGeometry.resize((640, 480), (160, 120))
    space = Space((6000, 6000, 2000), (0, 0, 900), (120, 120, 30))
    vb = VolumeBuilder(rig, space, geometry)
    heatmaps = rng.uniform(0, 1, (6, 120, 160, 15)).astype(np.float32)
    start = time.perf_counter()
    vb.bev(heatmaps)
    kernel_seconds = time.perf_counter() - start
    done = threading.Event()
    ticks: list[float] = []

    def kernel() -> None:
        for _ in range(3):
            vb.bev(heatmaps)
        done.set()

    worker = threading.Thread(target=kernel)
    worker.start()
    while not done.is_set():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    worker.join()
    gaps = np.diff(ticks)
    # With the GIL held the main thread would stall for whole kernel calls.
    assert len(ticks) > 5 and gaps.max() < max(0.5 * kernel_seconds, 0.02), (gaps.max(), kernel_seconds)


def test_results_are_identical_across_threads(setup):
    rig, geometry, space, heatmaps = setup
    vb = VolumeBuilder(rig, space, geometry)
    expected = vb.bev(heatmaps)
    results: list[np.ndarray] = [None] * 4  # type: ignore[list-item]

    def run(i: int) -> None:
        results[i] = vb.bev(heatmaps)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(np.array_equal(r, expected) for r in results)


def test_outputs_are_owned_contiguous_and_writable(setup):
    rig, geometry, space, heatmaps = setup
    bev = VolumeBuilder(rig, space, geometry).bev(heatmaps)
    assert bev.flags.c_contiguous and bev.flags.writeable and bev.flags.owndata is False  # numpy views the Rust Vec
    tensor = VolumeBuilder(rig, space, geometry).bev(torch.from_numpy(heatmaps))
    assert tensor.is_contiguous()


def test_the_type_stub_matches_the_compiled_module():
    package = Path(__import__("fastervoxelpose").__file__).parent
    assert (package / "py.typed").exists() and (package / "_core.pyi").exists()
    result = subprocess.run([sys.executable, "-m", "mypy.stubtest", "fastervoxelpose._core"], capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stdout + result.stderr
