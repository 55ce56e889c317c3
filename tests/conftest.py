"""Shared fixtures: real data from ../shared/data (skipped when absent) and random rigs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fastervoxelpose import Camera, CameraRig

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

PANOPTIC_HD5 = ["00_03", "00_06", "00_12", "00_13", "00_23"]


def need(path: Path) -> Path:
    """`path`, or skip the test when the real data is not available."""
    if not path.exists():
        pytest.skip(f"real data not available: {path}")
    return path


def data_path(*parts: str) -> Path:
    return need(DATA.joinpath(*parts))


def small_panoptic_checkpoint(path: Path) -> Path:
    """A seeded untrained Panoptic-preset model for the real HD frames at a quarter of the
    backbone's resolution (480x256 input, 120x64 heatmaps, 16^3 cubes, 2 people), saved to `path`."""
    from fastervoxelpose import HeatmapGeometry, ModelConfig
    from fastervoxelpose.io.checkpoints import save_checkpoint
    from fastervoxelpose.models import FasterVoxelPose

    torch.manual_seed(0)
    save_checkpoint(FasterVoxelPose(ModelConfig.panoptic(
        heatmap_geometry=HeatmapGeometry.letterbox((1920, 1080), (480, 256), (120, 64)), cube_voxels=16,
        max_people=2)), path)
    return path


class Recovering:
    """A recovering proposal gate (:class:`fastervoxelpose.core.proposal_gates.RecoveringGate`)
    that keeps every proposal and recovers ``extra`` ``(M, 3)``; ``seen``: the roots it was given."""

    def __init__(self, extra: np.ndarray):
        self.extra = np.asarray(extra, dtype=np.float64)
        self.seen: np.ndarray | None = None

    def __call__(self, roots: np.ndarray) -> np.ndarray:
        return np.ones(len(roots), bool)

    def recover(self, roots: np.ndarray) -> np.ndarray:
        self.seen = roots
        return self.extra


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """R (world->camera) of a camera at `centre` looking at `target`, world z up, image y down."""
    forward = (target - centre) / np.linalg.norm(target - centre)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def random_rig(rng: np.random.Generator, num_cameras: int, target: np.ndarray, image_size=(640, 480),
               distortion: bool = True, radius=(3500.0, 7000.0)) -> CameraRig:
    """Cameras around `target` at random radii, heights and yaw, looking near it."""
    cams = []
    W, H = image_size
    for i in range(num_cameras):
        angle = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(*radius)
        centre = target + np.array([r * np.cos(angle), r * np.sin(angle), rng.uniform(500, 2500)])
        R = look_at(centre, target + rng.normal(0, 300, 3))
        f = rng.uniform(0.7, 1.3) * W
        dist = np.array([rng.uniform(-0.3, 0.1), rng.uniform(-0.05, 0.15), rng.normal(0, 1e-3), rng.normal(0, 1e-3),
                         rng.uniform(-0.03, 0.01)]) if distortion else None
        cams.append(Camera.from_rotation_centre(R, centre, np.array([[f, 0, W / 2 + rng.normal(0, 10)],
                                                                     [0, f * rng.uniform(0.98, 1.02), H / 2],
                                                                     [0, 0, 1]]), dist, image_size=image_size,
                                                name=f"cam{i}"))
    return CameraRig(tuple(cams))


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Tests run many small torch ops: one intra-op thread is faster for them and keeps their time
    steady on a busy 2-core machine (OpenMP threads spin when the cores are shared)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(autouse=True, scope="session")
def onnx_export_cache(tmp_path_factory):
    """The ONNX exports that ``infer`` (``--backend auto``/``onnx``) caches go to a folder of this
    session, not the user's ~/.cache."""
    import os

    previous = os.environ.get("FASTERVOXELPOSE_CACHE")
    os.environ["FASTERVOXELPOSE_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if previous is None:
        os.environ.pop("FASTERVOXELPOSE_CACHE", None)
    else:
        os.environ["FASTERVOXELPOSE_CACHE"] = previous


def infer_until_lines_then_sigterm(argv: list[str], out: Path, lines: int = 2,
                                   env: dict[str, str] | None = None) -> tuple[int, str]:
    """``fastervoxelpose`` ``argv`` in a child process, SIGTERM once ``lines`` frames are in the
    temporary output of ``out`` (``.<name>.partial-*``); its exit code and stderr."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "python"), **(env or {})}
    proc = subprocess.Popen([sys.executable, "-m", "fastervoxelpose", *argv], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    try:
        while True:
            parts = list(out.parent.glob(f".{out.name}.partial-*"))
            if parts and parts[0].read_bytes().count(b"\n") >= lines:
                break
            assert proc.poll() is None and time.time() < deadline, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err
