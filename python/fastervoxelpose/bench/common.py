"""Shared pieces of the benchmarks: the Panoptic scene, timing and machine description."""

from __future__ import annotations

import functools
import json
import os
import resource
import statistics
import time
from dataclasses import dataclass
from importlib import resources
from typing import Any, Callable, TypeVar

import numpy as np
import torch

from ..core.cameras import Camera, CameraRig
from ..core.geometry import HeatmapGeometry
from ..core.heatmap_render import render_heatmaps
from ..core.cpu import cpu_flags, cpu_model
from ..core.kernels import get_num_threads as get_core_threads

#: A standing person in panoptic15 order, root on the floor, facing +y (mm).
STANDING_PANOPTIC15 = np.array([
    [0, 0, 1500], [0, 80, 1620], [0, 0, 950], [180, 0, 1450], [230, 20, 1180], [250, 60, 930], [100, 0, 930],
    [110, 30, 500], [110, 0, 80], [-180, 0, 1450], [-230, 20, 1180], [-250, 60, 930], [-100, 0, 930],
    [-110, 30, 500], [-110, 0, 80]], dtype=np.float64)

#: Where the benchmark's people stand (x, y mm) and which way they face (radians).
PEOPLE = [(-1200.0, -1500.0, 0.3), (800.0, -400.0, 2.0), (-300.0, 900.0, -1.2), (1500.0, 1200.0, 3.0),
          (-2200.0, 300.0, 0.9), (2500.0, -2000.0, -2.4), (300.0, -2600.0, 1.6), (-1500.0, 2200.0, -0.5),
          (2000.0, 2600.0, 2.6), (-2800.0, -2400.0, -1.9)]


def panoptic_rig() -> CameraRig:
    """The five real Panoptic HD cameras shipped with the package."""
    path = resources.files("fastervoxelpose") / "data" / "panoptic_160906_hd5.json"
    with resources.as_file(path) as file:
        return CameraRig.from_json(file)


def scene_poses(people: int) -> np.ndarray:
    """``(P, 15, 3)`` world poses of the benchmark people."""
    return place_people(PEOPLE[:people])


def place_people(placements: list[tuple[float, float, float]]) -> np.ndarray:
    """``(P, 15, 3)`` standing people at ``(x mm, y mm, yaw rad)``."""
    poses = []
    for x, y, yaw in placements:
        c, s = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        poses.append(STANDING_PANOPTIC15 @ rotation.T + [x, y, 0])
    return np.stack(poses)


#: A standing COCO-17 person (mm, facing +y, feet at z = 0).
STANDING_COCO17 = np.array([[0, 60, 1650], [-35, 80, 1680], [35, 80, 1680], [-80, 40, 1660], [80, 40, 1660],
                            [-190, 0, 1420], [190, 0, 1420], [-240, 0, 1150], [240, 0, 1150], [-260, 40, 900],
                            [260, 40, 900], [-110, 0, 950], [110, 0, 950], [-120, 20, 500], [120, 20, 500],
                            [-120, 0, 80], [120, 0, 80]], dtype=np.float64)


def standing_people(n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 17, 3)`` standing COCO-17 people 1 m apart on a 4-wide grid in the Shelf space, headings from ``rng``."""
    out = []
    for i in range(n):
        a = rng.uniform(-np.pi, np.pi)
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        out.append(STANDING_COCO17 @ rot.T + [-1500 + 1000 * (i % 4), -1000 + 1000 * (i // 4), 0])
    return np.stack(out)


def nearest_poses(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each pose of ``a`` ``(A, J, 3)``, the pose of ``b`` ``(B >= 1, J, 3)`` nearest to it by
    mean joint distance: that distance ``(A,)`` and the index into ``b`` ``(A,)``."""
    d = np.linalg.norm(a[:, None] - b[None], axis=-1).mean(-1)  # (A, B)
    nearest = d.argmin(1)
    return d[np.arange(len(a)), nearest], nearest


def scene_heatmaps(rig: CameraRig, geometry: HeatmapGeometry, poses: np.ndarray) -> np.ndarray:
    """Channel-last Gaussian heatmaps of the poses in every view (reference sigma 3)."""
    pixels = []
    for cam in rig:
        px, valid = cam.project(poses.reshape(-1, 3))
        px[~valid] = np.nan
        pixels.append(px.reshape(poses.shape[0], poses.shape[1], 2))
    # render_heatmaps takes original-image pixels and applies the geometry itself
    return render_heatmaps(pixels, [geometry] * len(rig), sigma=3.0)


_Benchmark = TypeVar("_Benchmark", bound=Callable[..., Any])


def flushes_denormals(benchmark: _Benchmark) -> _Benchmark:
    """Runs `benchmark` with torch flushing subnormal floats to zero, then restores IEEE behaviour.

    Gaussian heatmap tails are full of subnormal floats and they slow the torch reference down
    (the Rust core flushes values below 2^-60 itself). The flag is processor state of the calling
    thread, so left set it would leak into the caller's numpy and tests.
    """
    @functools.wraps(benchmark)
    def flushed(*args: Any, **kwargs: Any) -> Any:
        torch.set_flush_denormal(True)
        try:
            return benchmark(*args, **kwargs)
        finally:
            torch.set_flush_denormal(False)
    return flushed  # type: ignore[return-value]


def median_ms(call: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    """Median wall-clock milliseconds of ``repeats`` calls after ``warmup`` untimed ones."""
    return time_calls(call, repeats, warmup).median_ms


def check_run_arguments(repeats: int, people: int | None = None) -> None:
    """The benchmarks' common command-line checks: ``--repeats`` >= 1 and ``--people`` in 1..10."""
    if repeats < 1:
        raise ValueError(f"--repeats: expected at least 1, got {repeats}")
    if people is not None and not 1 <= people <= 10:
        raise ValueError(f"--people: expected 1..10, got {people}")


def write_json(report: Any, path: str | None) -> None:
    """Writes a benchmark's report as JSON to ``path`` (the ``--json`` option), if given."""
    if path:
        with open(path, "w") as f:
            json.dump(report, f, indent=1)


def machine_summary() -> str:
    return (f"{cpu_model()}, {os.cpu_count()} logical cores, "
            f"torch {torch.__version__} with {torch.get_num_threads()} threads, "
            f"Rust core threads {get_core_threads()}")


def rust_simd_path() -> str:
    """The SIMD path the Rust kernels chose on this CPU and why, e.g. ``"avx2 (the CPU has avx2
    and fma but not avx512f, ...)"``."""
    from ..core import kernels

    chosen = kernels.simd_path()
    if chosen is None:
        return "unknown (the compiled Rust core predates simd_path: rebuild it, scripts/setup.sh)"
    path, reason = chosen
    return f"{path} ({reason})"


@dataclass
class Timing:
    """Repeated wall-clock timings of one call, in milliseconds."""

    times_ms: list[float]

    @property
    def median_ms(self) -> float:
        return statistics.median(self.times_ms)

    @property
    def min_ms(self) -> float:
        return min(self.times_ms)

    def summary(self) -> dict[str, float]:
        return {"median_ms": self.median_ms, "min_ms": self.min_ms, "repeats": len(self.times_ms)}


def time_calls(call: Callable[[], object], repeats: int, warmup: int = 3) -> Timing:
    """Times ``repeats`` calls after ``warmup`` untimed ones."""
    if repeats < 1:
        raise ValueError(f"repeats: expected at least 1, got {repeats}")
    for _ in range(warmup):
        call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(1e3 * (time.perf_counter() - start))
    return Timing(times)


def has_amx_bf16() -> bool:
    """True where the CPU advertises AMX bfloat16 tiles (``amx_bf16``)."""
    return "amx_bf16" in cpu_flags()


def load_average() -> tuple[float, float, float]:
    """The 1, 5 and 15 minute load averages (zeros where the OS has none)."""
    try:
        return os.getloadavg()
    except OSError:
        return (0.0, 0.0, 0.0)


def peak_rss_mb() -> float:
    """This process's peak resident set size so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def hardware() -> dict[str, Any]:
    """What the numbers were measured on, for every JSON report."""
    flags = cpu_flags()
    return {"cpu": cpu_model(), "logical_cores": os.cpu_count(),
            "simd": [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile") if f in flags],
            "rust_simd": rust_simd_path(),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "rust_core_threads": get_core_threads(),
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset"),
            "gomp_spincount": os.environ.get("GOMP_SPINCOUNT", "unset"),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
            "load_average": list(load_average())}


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World->camera rotation of a camera at ``centre`` looking at ``target`` (z up, image y down)."""
    forward = target - centre
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def ring_rig(cameras: int, space_m: float, image_size: tuple[int, int] = (1920, 1080)) -> CameraRig:
    """``cameras`` HD cameras evenly on a ring around a square space of ``space_m`` metres, 2.5 m
    high, each looking at the space's centre at 1 m, with a focal length that fits the space in
    the image (the synthetic rigs of the scaling study)."""
    if cameras < 1:
        raise ValueError(f"cameras: expected at least 1, got {cameras}")
    radius = 0.75 * space_m * 1000.0 * np.sqrt(2.0)
    width, height = image_size
    focal = 0.5 * width * radius / (0.75 * space_m * 1000.0)
    target = np.array([0.0, 0.0, 1000.0])
    cams = []
    for i in range(cameras):
        angle = 2 * np.pi * (i + 0.5) / cameras
        centre = np.array([radius * np.cos(angle), radius * np.sin(angle), 2500.0])
        cams.append(Camera(R=look_at(centre, target), centre=centre, fx=focal, fy=focal, cx=width / 2, cy=height / 2,
                           image_size=image_size, name=f"ring{i:02d}"))
    return CameraRig(tuple(cams))


def scattered_people(people: int, space_m: float, seed: int = 0) -> np.ndarray:
    """``(P, 15, 3)`` standing people at random positions at least 1 m apart inside the central
    80% of a ``space_m`` square space (for the larger spaces of the scaling study)."""
    rng = np.random.default_rng(seed)
    half = 0.4 * space_m * 1000.0
    placed: list[tuple[float, float, float]] = []
    while len(placed) < people:
        x, y = rng.uniform(-half, half, 2)
        if all((x - px) ** 2 + (y - py) ** 2 > 1000.0 ** 2 for px, py, _ in placed):
            placed.append((float(x), float(y), float(rng.uniform(-np.pi, np.pi))))
    return place_people(placed)
