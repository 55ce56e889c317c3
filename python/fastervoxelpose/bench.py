"""Benchmarks that print ratios against a baseline measured in the same run.

``python -m fastervoxelpose.bench volume`` (or ``fastervoxelpose bench volume``) times the Rust
volume core against the plain ``grid_sample`` torch reference in the Panoptic setting: the five
real HD cameras of the CMU Panoptic 160906 calibration, 1920x1080 images letterboxed to 960x512,
240x128 heatmaps with 15 joints, an 8 x 8 x 2 m space of 80x80x20 voxels, and 64^3 person cubes
for 4 people with 0.8 m boxes. Timings are medians over repeated calls after a warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass
from importlib import resources
from typing import Callable, Sequence

import numpy as np
import torch

from .cameras import CameraRig
from .geometry import HeatmapGeometry
from .heatmap_render import render_heatmaps
from .space import Space
from .volume import VolumeBuilder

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
    poses = []
    for x, y, yaw in PEOPLE[:people]:
        c, s = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        poses.append(STANDING_PANOPTIC15 @ rotation.T + [x, y, 0])
    return np.stack(poses)


def scene_heatmaps(rig: CameraRig, geometry: HeatmapGeometry, poses: np.ndarray) -> np.ndarray:
    """Channel-last Gaussian heatmaps of the poses in every view (reference sigma 3)."""
    pixels = []
    for cam in rig:
        px, valid = cam.project(poses.reshape(-1, 3))
        px[~valid] = np.nan
        pixels.append(px.reshape(poses.shape[0], poses.shape[1], 2))
    return render_heatmaps([geometry.image_to_heatmap_points(p.reshape(-1, 2)).reshape(p.shape) for p in pixels],
                           [geometry] * len(rig), sigma=3.0)


def median_ms(call: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


@dataclass
class Row:
    kernel: str
    rust_ms: float
    torch_ms: float
    target: str

    @property
    def ratio(self) -> float:
        return self.torch_ms / self.rust_ms


def volume_benchmark(repeats: int = 30, people: int = 4, box_mm: float = 800.0) -> list[Row]:
    # Gaussian heatmap tails are full of subnormal floats; let the torch reference flush them so
    # it is not slowed by them (the Rust core flushes values below 2^-60 itself).
    torch.set_flush_denormal(True)
    rig = panoptic_rig()
    geometry = HeatmapGeometry.letterbox((1920, 1080), (960, 512), (240, 128))
    space = Space((8000.0, 8000.0, 2000.0), (0.0, -500.0, 800.0), (80, 80, 20))
    poses = scene_poses(people)
    heatmaps = scene_heatmaps(rig, geometry, poses)
    heatmaps_torch = torch.from_numpy(np.ascontiguousarray(heatmaps.transpose(0, 3, 1, 2)))
    roots = poses[:, 2]
    centres = roots + [0.0, 0.0, 0.0]
    boxes = np.full((people, 2), box_mm)
    cells = np.round(space.world_to_index(roots)[:, :2]).astype(np.int64)
    cells = np.concatenate([cells, np.tile(cells[:1], (10 - len(cells), 1))]) if len(cells) < 10 else cells

    builds = max(3, repeats // 6)
    rust_table_ms = median_ms(lambda: VolumeBuilder(rig, space, geometry, backend="rust"), builds, warmup=1)
    torch_builder = VolumeBuilder(rig, space, geometry, backend="torch")
    torch_grid_ms = median_ms(lambda: torch_builder._torch.geometry.sampling_grid(
        torch.from_numpy(space.voxel_centres().reshape(-1, 3)), "mean"), builds, warmup=1)
    rust = VolumeBuilder(rig, space, geometry, backend="rust")
    torch_builder.bev(heatmaps_torch)  # build and cache the grid

    rows = [Row("table build (per rig, once)", rust_table_ms, torch_grid_ms, "<= 100 ms")]
    bev_rust = median_ms(lambda: rust.bev(heatmaps), repeats)
    bev_torch = median_ms(lambda: torch_builder.bev(heatmaps_torch), repeats)
    rows.append(Row("bird's-eye map (J, 80, 80)", bev_rust, bev_torch, "<= 3 ms, >= 10x"))
    rows.append(Row("columns at 10 cells (10, J, 20)", median_ms(lambda: rust.columns(heatmaps, cells), repeats),
                    median_ms(lambda: torch_builder.columns(heatmaps_torch, cells), repeats), ""))
    planes_rust = median_ms(lambda: rust.person_planes(heatmaps, centres, boxes), repeats)
    planes_torch = median_ms(lambda: torch_builder.person_planes(heatmaps_torch, centres, boxes), max(3, repeats // 5))
    rows.append(Row(f"person planes, {people} people, 64^3, {box_mm / 1000:.1f} m box", planes_rust, planes_torch,
                    f"<= {1.5 * people:.1f} ms (1.5 ms/person)"))
    rows.append(Row("  per person", planes_rust / people, planes_torch / people, "<= 1.5 ms"))
    return rows


def format_rows(rows: Sequence[Row]) -> str:
    lines = [f"{'kernel':<46} {'rust ms':>9} {'torch ms':>9} {'ratio':>7}  target",
             "-" * 90]
    for r in rows:
        lines.append(f"{r.kernel:<46} {r.rust_ms:>9.3f} {r.torch_ms:>9.3f} {r.ratio:>6.1f}x  {r.target}")
    return "\n".join(lines)


def machine_summary() -> str:
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical cores, "
            f"torch {torch.__version__} with {torch.get_num_threads()} threads, "
            f"rayon threads {os.environ.get('RAYON_NUM_THREADS', 'all')}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("suite", choices=["volume"], help="what to benchmark")
    parser.add_argument("--repeats", type=int, default=30, help="timed calls per kernel (median reported)")
    parser.add_argument("--people", type=int, default=4, choices=range(1, len(PEOPLE) + 1), metavar="1-10")
    parser.add_argument("--box-mm", type=float, default=800.0, help="person box width and depth")
    parser.add_argument("--json", help="also write the rows to this JSON file")


def run(args: argparse.Namespace) -> int:
    rows = volume_benchmark(args.repeats, args.people, args.box_mm)
    print("Volume core, Panoptic setting: 5 real HD cameras (CMU Panoptic 160906), 240x128 heatmaps, 15 joints,")
    print(f"80x80x20 voxels, 64^3 cubes; median of {args.repeats} calls. Machine: {machine_summary()}")
    print(format_rows(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine_summary(), "rows": [asdict(r) | {"ratio": r.ratio} for r in rows]}, f,
                      indent=1)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fastervoxelpose.bench", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
