"""Embedding the volume core in PyTorch code: forked and spawned DataLoader workers, pickling, the
Rust thread count, the batch axis, dtypes, devices and gradients."""

from __future__ import annotations

import copy
import os
import pickle
import warnings

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

import fastervoxelpose
from fastervoxelpose import HeatmapGeometry, Space, VolumeBuilder
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.volume import NoGradientWarning, PreparedBatch, PreparedHeatmaps

from conftest import random_rig
from test_models_support import batch, small_config

#: A worker that has not delivered a batch after this long is taken as hung (the loader raises).
WORKER_TIMEOUT_S = 30
FRAMES = 6


def make_builder(backend: str = "rust") -> VolumeBuilder:
    rig = random_rig(np.random.default_rng(7), 3, np.array([0.0, 0.0, 900.0]))
    return VolumeBuilder(rig, Space((4000, 4000, 2000), (0, 0, 900), (10, 12, 6)),
                         HeatmapGeometry.resize((640, 480), (40, 30)), backend=backend)


def frame_heatmaps(index: int, batch_size: int | None = None) -> np.ndarray:
    """Frame ``index``: ``(3, 30, 40, 5)`` (or a batch of them) float32 in [0, 1]."""
    shape = (3, 30, 40, 5) if batch_size is None else (batch_size, 3, 30, 40, 5)
    return np.random.default_rng(index).uniform(0, 1, shape).astype(np.float32)


class BevDataset(Dataset):
    """Frame i's bird's-eye map and person planes from a builder made in the main process, and the
    worker's Rust thread count."""

    def __init__(self, builder: VolumeBuilder):
        self.builder = builder

    def __len__(self) -> int:
        return FRAMES

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor, int]:
        heatmaps = frame_heatmaps(index)
        planes = self.builder.person_planes(heatmaps, [[0, 0, 900]], [[1500, 1500]], cube_voxels=8).planes
        return (torch.from_numpy(self.builder.bev(heatmaps)), torch.from_numpy(planes),
                fastervoxelpose.get_num_threads())


def main_process_results(builder: VolumeBuilder) -> tuple[torch.Tensor, torch.Tensor]:
    items = [BevDataset(builder)[i] for i in range(FRAMES)]
    return torch.stack([item[0] for item in items]), torch.stack([item[1] for item in items])


def load_all(loader: DataLoader) -> tuple[torch.Tensor, torch.Tensor, list[int]]:
    batches = list(loader)
    return (torch.cat([b[0] for b in batches]), torch.cat([b[1] for b in batches]),
            [int(t) for b in batches for t in b[2]])


# --- worker processes ---------------------------------------------------------------------------
def test_forked_dataloader_workers_never_hang_and_match_the_main_process_in_20_runs():
    builder = make_builder()  # its table was built on the Rust pool of this process
    with fastervoxelpose.num_threads(2):
        bev, planes = main_process_results(builder)  # and it has run kernels here
        for run in range(20):
            loader = DataLoader(BevDataset(builder), batch_size=2, num_workers=2, multiprocessing_context="fork",
                                timeout=WORKER_TIMEOUT_S)
            got_bev, got_planes, threads = load_all(loader)
            assert torch.equal(got_bev, bev) and torch.equal(got_planes, planes), f"run {run}"
            assert threads == [2] * FRAMES  # the thread count is inherited, the pool is the child's own


def test_an_unused_builder_made_before_the_fork_works_in_the_workers():
    builder = make_builder()
    loader = DataLoader(BevDataset(builder), batch_size=3, num_workers=2, multiprocessing_context="fork",
                        timeout=WORKER_TIMEOUT_S)
    got_bev, _, _ = load_all(loader)
    assert torch.equal(got_bev, main_process_results(builder)[0])


def test_spawned_dataloader_workers_unpickle_the_builder_and_match_the_main_process_over_20_epochs():
    # A loader with 2 fresh spawn workers takes 13-17 s to start on this 2-core machine (each worker
    # imports torch), so by default its workers are started once and it runs 20 times over them;
    # FVP_TEST_SPAWN_LOADERS=20 starts 20 fresh loaders (~5 minutes).
    builder = make_builder()
    bev, planes = main_process_results(builder)
    for run in range(int(os.environ.get("FVP_TEST_SPAWN_LOADERS", "1"))):
        loader = DataLoader(BevDataset(builder), batch_size=2, num_workers=2, multiprocessing_context="spawn",
                            persistent_workers=True, timeout=120)
        for epoch in range(20):
            got_bev, got_planes, _ = load_all(loader)
            assert torch.equal(got_bev, bev) and torch.equal(got_planes, planes), f"loader {run}, epoch {epoch}"


class PoseDataset(Dataset):
    def __init__(self, model: FasterVoxelPose, heatmaps: torch.Tensor, rig):
        self.model, self.heatmaps, self.rig = model, heatmaps, rig

    def __len__(self) -> int:
        return len(self.heatmaps)

    def __getitem__(self, index: int) -> torch.Tensor:
        with torch.no_grad():
            return self.model(self.heatmaps[index:index + 1], self.rig).poses[0]


def test_a_model_holding_a_builder_runs_in_forked_workers():
    cfg = small_config()
    rig = random_rig(np.random.default_rng(3), 3, np.array([0.0, -500.0, 900.0]), image_size=(1920, 1080))
    torch.manual_seed(0)
    model = FasterVoxelPose(cfg).eval()
    heatmaps, _, _ = batch(rig, cfg, [1, 2, 1, 0])
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # torch multi-threaded in the parent (its workers run torch on one thread)
    try:
        with torch.no_grad():
            expected = torch.stack([model(heatmaps[i:i + 1], rig).poses[0] for i in range(4)])
        assert model._builders  # the model now holds a built Rust builder
        for run in range(2):
            loader = DataLoader(PoseDataset(model, heatmaps, rig), batch_size=2, num_workers=2,
                                multiprocessing_context="fork", timeout=WORKER_TIMEOUT_S)
            assert torch.allclose(torch.cat(list(loader)), expected, atol=1e-4), f"run {run}"
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("backend", ["rust", "torch"])
def test_a_builder_pickles_and_its_copy_gives_the_same_results(backend):
    builder = make_builder(backend)
    heatmaps = frame_heatmaps(0)
    coverage = builder.coverage()
    for clone in (pickle.loads(pickle.dumps(builder)), copy.deepcopy(builder)):
        assert clone.backend == backend and clone.aggregation == builder.aggregation
        assert clone.table_nbytes == builder.table_nbytes
        np.testing.assert_array_equal(clone.bev(heatmaps), builder.bev(heatmaps))
        np.testing.assert_array_equal(clone.columns(heatmaps, [[1, 2], [3, 4]]), builder.columns(heatmaps, [[1, 2], [3, 4]]))
        assert clone._coverage is not None  # travelled, not recomputed
        np.testing.assert_array_equal(clone.coverage(), coverage)


# --- threads ------------------------------------------------------------------------------------
def test_the_rust_thread_count_is_set_by_function_and_context_manager():
    fastervoxelpose.set_num_threads(None)
    default = fastervoxelpose.get_num_threads()
    assert default >= 1
    builder = make_builder()
    heatmaps = frame_heatmaps(1)
    reference = builder.bev(heatmaps)
    try:
        fastervoxelpose.set_num_threads(1)
        assert fastervoxelpose.get_num_threads() == 1
        np.testing.assert_array_equal(builder.bev(heatmaps), reference)
        with fastervoxelpose.num_threads(3):
            assert fastervoxelpose.get_num_threads() == 3
            np.testing.assert_array_equal(builder.bev(heatmaps), reference)
            with pytest.raises(RuntimeError, match="inside"):
                with fastervoxelpose.num_threads(2):
                    assert fastervoxelpose.get_num_threads() == 2
                    raise RuntimeError("inside")
            assert fastervoxelpose.get_num_threads() == 3
        assert fastervoxelpose.get_num_threads() == 1
        with fastervoxelpose.num_threads(None):
            assert fastervoxelpose.get_num_threads() == default
        assert fastervoxelpose.get_num_threads() == 1
        for bad in (0, -2, 1.5, True, "2"):
            with pytest.raises(ValueError, match="threads: expected a positive integer"):
                fastervoxelpose.set_num_threads(bad)  # type: ignore[arg-type]
            with pytest.raises(ValueError, match="threads: expected a positive integer"):
                with fastervoxelpose.num_threads(bad):  # type: ignore[arg-type]
                    pass
        assert fastervoxelpose.get_num_threads() == 1
    finally:
        fastervoxelpose.set_num_threads(None)
    assert fastervoxelpose.get_num_threads() == default


# --- tensors ------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["rust", "torch"])
@pytest.mark.parametrize("as_torch", [False, True])
def test_a_leading_batch_axis_gives_the_per_frame_results_stacked(backend, as_torch):
    builder = make_builder(backend)
    frames = frame_heatmaps(2, batch_size=3)
    channel_first = frames.transpose(0, 1, 4, 2, 3).copy()
    cells = np.array([[1, 2], [9, 11], [0, 0]])
    per_frame_cells = np.stack([cells, cells[::-1], cells // 2])
    centres = np.array([[0, 0, 900], [500, -300, 1000]], float)
    boxes = np.array([[1500, 1500], [800, 1200]], float)
    per_frame_centres = centres[None] + np.array([[0, 0, 0], [100, 0, 0], [0, -200, 50]], float)[:, None]
    for data in (frames, channel_first):
        hm = torch.from_numpy(data) if as_torch else data
        prepared = builder.prepare(hm)
        assert isinstance(prepared, PreparedBatch) and len(prepared) == 3 and prepared.joints == 5
        assert all(isinstance(frame, PreparedHeatmaps) for frame in prepared.frames)
        stack = torch.stack if as_torch else np.stack
        for batched_input in (hm, prepared):
            np.testing.assert_array_equal(builder.bev(batched_input), stack([builder.bev(f) for f in hm]))
            np.testing.assert_array_equal(builder.volume(batched_input), stack([builder.volume(f) for f in hm]))
            np.testing.assert_array_equal(builder.columns(batched_input, cells),
                                          stack([builder.columns(f, cells) for f in hm]))
            np.testing.assert_array_equal(builder.columns(batched_input, per_frame_cells),
                                          stack([builder.columns(f, c) for f, c in zip(hm, per_frame_cells)]))
            result = builder.person_planes(batched_input, per_frame_centres, boxes[None].repeat(3, 0), cube_voxels=8)
            singles = [builder.person_planes(f, c, boxes, cube_voxels=8) for f, c in zip(hm, per_frame_centres)]
            assert result.planes.shape == (3, 2, 3, 5, 8, 8) and result.origins.shape == (3, 2, 3)
            np.testing.assert_array_equal(result.planes, stack([s.planes for s in singles]))
            np.testing.assert_array_equal(result.origins, np.stack([s.origins for s in singles]))
            shared = builder.person_planes(batched_input, centres, boxes, cube_voxels=8)
            np.testing.assert_array_equal(shared.planes[1], builder.person_planes(hm[1], centres, boxes,
                                                                                  cube_voxels=8).planes)
        assert isinstance(builder.bev(hm), torch.Tensor if as_torch else np.ndarray)


def test_bad_batches_name_the_argument():
    builder = make_builder()
    frames = frame_heatmaps(3, batch_size=2)
    with pytest.raises(ValueError, match=r"heatmaps: expected a batch of at least one frame, got shape \(0, 3"):
        builder.bev(frames[:0])
    with pytest.raises(ValueError, match=r"heatmaps: expected 3 views .* got shape \(2, 2, 30, 40, 5\)"):
        builder.bev(frames[:, :2])
    with pytest.raises(ValueError, match=r"heatmaps: expected 4 dimensions .* or 5 with a leading batch axis"):
        builder.bev(frames[None])
    with pytest.raises(ValueError, match=r"cells: expected shape \(2, N, 2\), got \(3, 1, 2\)"):
        builder.columns(frames, np.zeros((3, 1, 2), np.int64))
    with pytest.raises(ValueError, match=r"centres: expected shape \(2, N, 3\), got \(1, 1, 3\)"):
        builder.person_planes(frames, [[[0, 0, 900]]], [[[1000, 1000]]], cube_voxels=8)
    with pytest.raises(ValueError, match="centres: expected numbers"):
        builder.person_planes(frames, [[0, 0], [1]], [[1000, 1000]], cube_voxels=8)


@pytest.mark.parametrize("backend", ["rust", "torch"])
def test_float16_bfloat16_and_float64_are_converted_and_returned_in_their_dtype(backend):
    builder = make_builder(backend)
    base = frame_heatmaps(4)
    reference = builder.bev(base)
    cases = [(base.astype(np.float16), 2e-3), (base.astype(np.float64), 1e-6),
             (torch.from_numpy(base).half(), 2e-3), (torch.from_numpy(base).bfloat16(), 2e-2),
             (torch.from_numpy(base).double(), 1e-6)]
    for heatmaps, tolerance in cases:
        out = builder.bev(heatmaps)
        assert type(out) is type(heatmaps) and out.dtype == heatmaps.dtype, (heatmaps.dtype, out.dtype)
        values = out.float().numpy() if isinstance(out, torch.Tensor) else out.astype(np.float32)
        # the reference is the float32 result of the same (rounded) input values
        rounded = heatmaps.float().numpy() if isinstance(heatmaps, torch.Tensor) else heatmaps.astype(np.float32)
        np.testing.assert_allclose(values, builder.bev(rounded), atol=tolerance, rtol=0)
        np.testing.assert_allclose(values, reference, atol=max(tolerance, 5e-3 if heatmaps.dtype in (
            np.float16, torch.float16) else 3e-2 if heatmaps.dtype == torch.bfloat16 else 1e-6), rtol=0)
    planes = builder.person_planes(torch.from_numpy(base).half(), [[0, 0, 900]], [[1500, 1500]], cube_voxels=8).planes
    assert planes.dtype == torch.float16


def test_the_rust_backend_refuses_tensors_off_the_cpu_instead_of_copying_them():
    builder = make_builder("rust")
    off_cpu = torch.empty((3, 30, 40, 5), device="meta")
    with pytest.raises(ValueError, match=r"heatmaps: expected a CPU tensor for the rust backend .* got one on meta; "
                                         r"build the VolumeBuilder with backend='torch' to run on meta"):
        builder.bev(off_cpu)
    with pytest.raises(ValueError, match="expected a CPU tensor"):
        builder.prepare(off_cpu[None])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_heatmaps_stay_on_the_device_with_the_torch_backend():
    builder = make_builder("torch")
    heatmaps = torch.from_numpy(frame_heatmaps(5, batch_size=2)).cuda()
    for data in (heatmaps, heatmaps.half()):
        out = builder.bev(data)
        assert out.device == heatmaps.device and out.dtype == data.dtype
        planes = builder.person_planes(data, [[0, 0, 900]], [[1500, 1500]], cube_voxels=8).planes
        assert planes.device == heatmaps.device
    np.testing.assert_allclose(builder.bev(heatmaps).cpu().numpy(), make_builder("rust").bev(heatmaps.cpu()),
                               atol=1e-5)
    with pytest.raises(ValueError, match="expected a CPU tensor for the rust backend"):
        make_builder("rust").bev(heatmaps)


def test_gradients_flow_through_the_torch_backend_and_the_rust_backend_warns_once():
    heatmaps = torch.from_numpy(frame_heatmaps(6)).requires_grad_()
    torch_builder = make_builder("torch")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = torch_builder.bev(heatmaps)
        planes = torch_builder.person_planes(heatmaps, [[0, 0, 900]], [[1500, 1500]], cube_voxels=8).planes
    assert out.requires_grad and planes.requires_grad
    (out.sum() + planes.sum()).backward()
    assert heatmaps.grad is not None and float(heatmaps.grad.abs().sum()) > 0

    rust_builder = make_builder("rust")
    with pytest.warns(NoGradientWarning, match="rust backend runs outside autograd") as record:
        for _ in range(3):
            out = rust_builder.bev(heatmaps)
            rust_builder.columns(heatmaps, [[1, 1]])
    assert len(record) == 1 and not out.requires_grad
    np.testing.assert_allclose(out.numpy(), torch_builder.bev(heatmaps).detach().numpy(), atol=1e-5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rust_builder.bev(heatmaps.detach())


def test_the_model_warns_once_that_heatmap_gradients_are_dropped():
    cfg = small_config()
    rig = random_rig(np.random.default_rng(3), 3, np.array([0.0, -500.0, 900.0]), image_size=(1920, 1080))
    model = FasterVoxelPose(cfg).eval()
    heatmaps, _, _ = batch(rig, cfg, [1])
    heatmaps.requires_grad_()
    with pytest.warns(NoGradientWarning, match="back-projection is not differentiable") as record:
        with torch.no_grad():
            model(heatmaps, rig)
            model(heatmaps, rig)
    assert len(record) == 1
