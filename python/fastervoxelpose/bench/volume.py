"""``fastervoxelpose bench volume``: the Rust volume core against the plain ``grid_sample`` torch
reference in the Panoptic setting: the five real HD cameras of the CMU Panoptic 160906
calibration, 1920x1080 images letterboxed to 960x512, 240x128 heatmaps with 15 joints, an
8 x 8 x 2 m space of 80x80x20 voxels, and 64^3 person cubes for 4 people with 0.8 m boxes.
Timings are medians (or minima: ``--statistic min``) over repeated calls after a warm-up.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np
import torch

from ..core.geometry import HeatmapGeometry
from ..core.space import Space
from ..core.threading_defaults import long_spin_note
from ..volume import VolumeBuilder
from .common import (PEOPLE, flushes_denormals, machine_summary, panoptic_rig, rust_simd_path, scene_heatmaps,
                     scene_poses, time_calls, write_json)

STATISTICS = ("median", "min")


@dataclass
class Row:
    kernel: str
    rust_ms: float
    torch_ms: float
    target: str

    @property
    def ratio(self) -> float:
        return self.torch_ms / self.rust_ms


@flushes_denormals
def volume_benchmark(repeats: int = 30, people: int = 4, box_mm: float = 800.0,
                     statistic: str = "median") -> list[Row]:
    """The rows of the table; each time is the ``statistic`` (``"median"`` or ``"min"``) of
    ``repeats`` calls. The minimum is the steadier figure on a loaded machine.

    Raises:
        ValueError: ``statistic`` is neither ``"median"`` nor ``"min"``.
    """
    if statistic not in STATISTICS:
        raise ValueError(f"statistic: expected one of {STATISTICS}, got {statistic!r}")

    def timed_ms(call: Callable[[], object], calls: int, warmup: int = 3) -> float:
        return getattr(time_calls(call, calls, warmup), f"{statistic}_ms")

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
    rust_table_ms = timed_ms(lambda: VolumeBuilder(rig, space, geometry, backend="rust"), builds, warmup=1)
    torch_builder = VolumeBuilder(rig, space, geometry, backend="torch")
    torch_grid_ms = timed_ms(lambda: torch_builder._torch.geometry.sampling_grid(
        torch.from_numpy(space.voxel_centres().reshape(-1, 3)), "mean"), builds, warmup=1)
    rust = VolumeBuilder(rig, space, geometry, backend="rust")
    torch_builder.bev(heatmaps_torch)  # build and cache the grid

    rows = [Row("table build (per rig, once)", rust_table_ms, torch_grid_ms, "<= 100 ms")]
    # A frame's heatmaps are checked and converted once (VolumeBuilder.prepare) and shared by
    # the bird's-eye map, the columns and the planes of that frame, as the model does.
    rows.append(Row("prepare heatmaps (per frame, shared)", timed_ms(lambda: rust.prepare(heatmaps), repeats),
                    timed_ms(lambda: torch_builder.prepare(heatmaps_torch), repeats), ""))
    frame, frame_torch = rust.prepare(heatmaps), torch_builder.prepare(heatmaps_torch)
    bev_rust = timed_ms(lambda: rust.bev(frame), repeats)
    bev_torch = timed_ms(lambda: torch_builder.bev(frame_torch), repeats)
    rows.append(Row("bird's-eye map (J, 80, 80)", bev_rust, bev_torch, "<= 3 ms, >= 10x"))
    rows.append(Row("columns at 10 cells (10, J, 20)", timed_ms(lambda: rust.columns(frame, cells), repeats),
                    timed_ms(lambda: torch_builder.columns(frame_torch, cells), repeats), ""))
    planes_rust = timed_ms(lambda: rust.person_planes(frame, centres, boxes), repeats)
    planes_torch = timed_ms(lambda: torch_builder.person_planes(frame_torch, centres, boxes), max(3, repeats // 5))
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=30, help="timed calls per kernel (their median or minimum is reported)")
    parser.add_argument("--people", type=int, default=4, choices=range(1, len(PEOPLE) + 1), metavar="1-10")
    parser.add_argument("--box-mm", type=float, default=800.0, help="person box width and depth")
    parser.add_argument("--statistic", choices=STATISTICS, default="median",
                        help="report the median or the minimum of the timed calls (steadier on a loaded machine)")
    parser.add_argument("--json", help="also write the rows to this JSON file")


def run(args: argparse.Namespace) -> int:
    rows = volume_benchmark(args.repeats, args.people, args.box_mm, args.statistic)
    print("Volume core, Panoptic setting: 5 real HD cameras (CMU Panoptic 160906), 240x128 heatmaps, 15 joints,")
    print(f"80x80x20 voxels, 64^3 cubes; {args.statistic} of {args.repeats} calls. Machine: {machine_summary()}")
    print(f"Rust kernels: SIMD path {rust_simd_path()}")
    print(format_rows(rows))
    if note := long_spin_note("the torch column 2-20x (the Rust column is unaffected)"):
        print(note)
    write_json({"machine": machine_summary(), "rust_simd": rust_simd_path(), "statistic": args.statistic, "rows": [asdict(r) | {"ratio": r.ratio} for r in rows]}, args.json)
    return 0
