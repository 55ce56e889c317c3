"""``fastervoxelpose bench scaling``: how the end-to-end time grows with people, cameras, space
and the JLN cube (the paper's appendix table and docs/METHOD.md §4.3).

* people 1..10 on the Panoptic rig (8 x 8 m, 80x80x20, 64^3 cubes);
* cameras 3, 5, 8, 12 (synthetic HD rings, :func:`~.common.ring_rig`) x spaces 8 x 8 m
  (80x80x20) and 16 x 16 m (160x160x20, the same 100 mm voxels), 10 people;
* JLN cubes 32^3, 48^3, 64^3 (4 people) with the networks' MACs (counted by forward hooks on the
  conv and linear layers, :func:`count_macs`) and parameters.

Every case runs in its own child process, so that its peak resident memory is its own
(``os.wait4`` rusage), next to the bytes of its Rust sampling table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from ..core.space import Space
from .common import (check_run_arguments, flushes_denormals, hardware, load_average, panoptic_rig, peak_rss_mb,
                     ring_rig, scattered_people, scene_heatmaps, scene_poses, write_json)
from .end_to_end import STAGES, FrameRunner, Sections, panoptic_model

__all__ = ["count_macs", "Case", "run_case", "scaling_benchmark", "HDN_STAGES", "JLN_STAGES"]

HDN_STAGES = ("prepare heatmaps", "bird's-eye map", "HDN 2D", "proposals", "columns + HDN 1D")
JLN_STAGES = ("person planes", "JLN", "fusion")


def count_macs(module: nn.Module, *inputs: Any) -> int:
    """Multiply-accumulates of one forward of ``module`` on ``inputs``, summed over its Conv1d/2d/3d,
    ConvTranspose1d/2d/3d and Linear layers (batch-norm, pooling and activations are not counted,
    as in the paper's MAC figures). A convolution costs out_elements x in_channels/groups x kernel
    volume; a transposed one in_elements x out_channels/groups x kernel volume."""
    total = 0

    def hook(layer: nn.Module, args: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        nonlocal total
        if isinstance(layer, nn.Linear):
            total += out.numel() * layer.in_features
            return
        kernel = int(np.prod(layer.kernel_size))  # type: ignore[arg-type]
        if isinstance(layer, (nn.ConvTranspose1d, nn.ConvTranspose2d, nn.ConvTranspose3d)):
            total += args[0].numel() * (layer.out_channels // layer.groups) * kernel
        else:
            in_channels = int(layer.in_channels)  # type: ignore[arg-type]
            total += out.numel() * (in_channels // int(layer.groups)) * kernel  # type: ignore[arg-type]

    kinds = (nn.Conv1d, nn.Conv2d, nn.Conv3d, nn.ConvTranspose1d, nn.ConvTranspose2d, nn.ConvTranspose3d, nn.Linear)
    handles = [m.register_forward_hook(hook) for m in module.modules() if isinstance(m, kinds)]
    try:
        with torch.inference_mode():
            module(*inputs)
    finally:
        for h in handles:
            h.remove()
    return total


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def network_macs(cube_voxels: int, joints: int = 15, space_voxels: tuple[int, int, int] = (80, 80, 20)) -> dict[str, Any]:
    """MACs and parameters of the four networks of one frame: the HDN (bird's-eye net on the
    space, height net on 10 columns) and the JLN of one person (plane net on 3 planes, weight net
    on their 3 x J maps)."""
    model, _ = panoptic_model(cube_voxels)
    model.eval()
    # the weight net's eval path folds BN into functional convolutions (hooks do not see them);
    # its training-mode path runs the same convolution as a module, with the same MACs
    model.weight_net.train()
    nx, ny, nz = space_voxels
    n = cube_voxels
    planes = torch.zeros(3, joints, n, n)
    jln = count_macs(model.plane_net, planes) + count_macs(model.weight_net, torch.zeros(3, joints, n, n))
    return {"cube_voxels": n, "jln_macs_per_person": jln,
            "hdn_macs": count_macs(model.birds_eye, torch.zeros(1, joints, nx, ny))
            + count_macs(model.height, torch.zeros(10, joints, nz)),
            "jln_parameters": count_parameters(model.plane_net) + count_parameters(model.weight_net),
            "hdn_parameters": count_parameters(model.birds_eye) + count_parameters(model.height)}


@dataclass(frozen=True)
class Case:
    """One scaling case: a rig (``"panoptic"`` or a ring of N cameras), a square space, people,
    the JLN cube, the CNN precision."""

    cameras: int
    space_m: float
    people: int
    cube_voxels: int = 64
    rig: str = "ring"
    bf16: bool = True

    def spec(self) -> str:
        return f"{self.rig},{self.cameras},{self.space_m:g},{self.people},{self.cube_voxels},{int(self.bf16)}"

    @classmethod
    def parse(cls, text: str) -> "Case":
        try:
            rig, cameras, space, people, cube, bf16 = text.split(",")
            return cls(int(cameras), float(space), int(people), int(cube), rig, bool(int(bf16)))
        except ValueError as exc:
            raise ValueError(f"--case: expected RIG,CAMERAS,SPACE_M,PEOPLE,CUBE,BF16 (e.g. ring,12,16,10,64,1), "
                             f"got {text!r}") from exc


@flushes_denormals
def run_case(case: Case, repeats: int, warmup: int = 2) -> dict[str, Any]:
    """Times one case in this process: total and per-stage medians (ms), table bytes, build time."""
    model, what = panoptic_model(case.cube_voxels)
    cfg = model.config
    if case.rig == "panoptic":
        if case.space_m != 8.0 or case.cameras != 5:
            raise ValueError(f"case: the panoptic rig has 5 cameras and an 8 m space, got {case}")
        rig, truth = panoptic_rig(), scene_poses(case.people)
    else:
        voxels = int(round(case.space_m * 10))
        voxels -= voxels % 4
        space = Space((case.space_m * 1000.0, case.space_m * 1000.0, 2000.0), (0.0, 0.0, 800.0), (voxels, voxels, 20))
        model.config = cfg = replace(cfg, space=space)
        rig, truth = ring_rig(case.cameras, case.space_m), scattered_people(case.people, case.space_m)
    heatmaps = scene_heatmaps(rig, cfg.heatmap_geometry, truth)
    start = time.perf_counter()
    runner = FrameRunner(model, rig, geometry="rust", bf16=case.bf16, people=case.people)
    build_ms = 1e3 * (time.perf_counter() - start)
    x = runner.prepare(heatmaps)
    for _ in range(warmup):
        runner.run(x)
    times, parts = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        runner.run(x)
        times.append(1e3 * (time.perf_counter() - start))
        sections = Sections()
        runner.run(x, sections)
        parts.append(dict(sections.totals))
    breakdown = {s: float(np.median([p.get(s, 0.0) for p in parts])) for s in STAGES}
    return {"case": case.__dict__, "space_voxels": list(cfg.space.voxels), "median_ms": float(np.median(times)),
            "min_ms": float(np.min(times)), "frames": len(times), "breakdown_ms": breakdown,
            "hdn_ms": sum(breakdown[s] for s in HDN_STAGES), "jln_ms": sum(breakdown[s] for s in JLN_STAGES),
            "table_bytes": runner.builder.table_nbytes, "builder_ms": build_ms, "model": what,
            "peak_rss_mb_self": peak_rss_mb()}


def _run_child(case: Case, repeats: int, env: dict[str, str] | None = None) -> dict[str, Any]:
    """Runs one case in a child process; adds its peak RSS (MiB) from ``wait4``."""
    cmd = [sys.executable, "-m", "fastervoxelpose.bench", "scaling", "--case", case.spec(), "--repeats", str(repeats)]
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode != 0:
        raise RuntimeError(f"scaling case {case.spec()} failed ({proc.returncode}): {stderr.decode()[-2000:]}")
    result = json.loads(stdout.decode().strip().splitlines()[-1])
    result["peak_rss_mb"] = usage.ru_maxrss / 1024.0
    return result


def scaling_benchmark(repeats: int = 10, people: Sequence[int] = tuple(range(1, 11)),
                      cameras: Sequence[int] = (3, 5, 8, 12), spaces: Sequence[float] = (8.0, 16.0),
                      cubes: Sequence[int] = (32, 48, 64), precisions: Sequence[bool] = (True, False),
                      crowd: int = 10) -> dict[str, Any]:
    load_before = load_average()
    people_rows = [_run_child(Case(5, 8.0, p, 64, "panoptic", bf16), repeats) for bf16 in precisions for p in people]
    space_rows = [_run_child(Case(c, s, crowd, 64, "ring", True), repeats) for s in spaces for c in cameras]
    cube_rows = []
    for n in cubes:
        row = _run_child(Case(5, 8.0, 4, n, "panoptic", True), repeats)
        row["networks"] = network_macs(n)
        cube_rows.append(row)
    return {"suite": "scaling", "hardware": hardware(), "load_average_before": list(load_before),
            "load_average_after": list(load_average()), "repeats": repeats,
            "people": people_rows, "spaces": space_rows, "cubes": cube_rows}


def _growth(rows: list[dict[str, Any]]) -> float:
    return rows[-1]["median_ms"] / rows[0]["median_ms"] - 1.0


def format_scaling(report: dict[str, Any]) -> str:
    out = []
    for bf16 in (True, False):
        rows = [r for r in report["people"] if r["case"]["bf16"] == bf16]
        if not rows:
            continue
        out.append(f"People, Panoptic rig, 64^3, {'bf16' if bf16 else 'fp32'} CNNs (median ms):\n")
        out.append("| people | " + " | ".join(str(r["case"]["people"]) for r in rows) + " |")
        out.append("|---|" + "---:|" * len(rows))
        for key, label in (("hdn_ms", "HDN"), ("jln_ms", "JLN"), ("median_ms", "total")):
            out.append(f"| {label} | " + " | ".join(f"{r[key]:.1f}" for r in rows) + " |")
        out.append(f"| peak RSS MiB | " + " | ".join(f"{r['peak_rss_mb']:.0f}" for r in rows) + " |")
        out.append(f"\ngrowth 1 -> {rows[-1]['case']['people']} people: {100 * _growth(rows):+.1f}% "
                   f"(the paper: +41.0%, 31.43 -> 44.33 ms)\n")
    out.append("Cameras x space, 10 people, 64^3, bf16 (median ms):\n")
    out.append("| space | cameras | voxels | total ms | HDN ms | JLN ms | table MiB | peak RSS MiB | table build ms |")
    out.append("|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in report["spaces"]:
        c = r["case"]
        out.append(f"| {c['space_m']:g} x {c['space_m']:g} m | {c['cameras']} | {'x'.join(map(str, r['space_voxels']))} | "
                   f"{r['median_ms']:.1f} | {r['hdn_ms']:.1f} | {r['jln_ms']:.1f} | {r['table_bytes'] / 2**20:.1f} | "
                   f"{r['peak_rss_mb']:.0f} | {r['builder_ms']:.0f} |")
    out.append("\nJLN cube size, 4 people, bf16:\n")
    out.append("| cube | JLN MACs / person | JLN MACs (4 people) | HDN MACs | JLN params | HDN params | planes ms | JLN ms | total ms |")
    out.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in report["cubes"]:
        n = r["networks"]
        out.append(f"| {n['cube_voxels']}^3 | {n['jln_macs_per_person'] / 1e9:.3f}G | {4 * n['jln_macs_per_person'] / 1e9:.3f}G | "
                   f"{n['hdn_macs'] / 1e9:.3f}G | {n['jln_parameters'] / 1e6:.3f}M | {n['hdn_parameters'] / 1e6:.3f}M | "
                   f"{r['breakdown_ms']['person planes']:.1f} | {r['breakdown_ms']['JLN']:.1f} | {r['median_ms']:.1f} |")
    return "\n".join(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=10, help="timed frames per case (median reported)")
    parser.add_argument("--people", type=int, nargs="+", default=list(range(1, 11)), help="people counts to sweep")
    parser.add_argument("--cameras", type=int, nargs="+", default=[3, 5, 8, 12])
    parser.add_argument("--spaces", type=float, nargs="+", default=[8.0, 16.0], help="square space sizes, metres")
    parser.add_argument("--cubes", type=int, nargs="+", default=[32, 48, 64], help="JLN cube voxels per axis")
    parser.add_argument("--fp32", action="store_true", help="also sweep people with fp32 CNNs")
    parser.add_argument("--case", help=argparse.SUPPRESS)  # one case in this process, JSON line on stdout
    parser.add_argument("--json", help="also write the report to this JSON file")


def run(args: argparse.Namespace) -> int:
    check_run_arguments(args.repeats)
    if args.case:
        print(json.dumps(run_case(Case.parse(args.case), args.repeats)))
        return 0
    bad = [p for p in args.people if not 1 <= p <= 10]
    if bad:
        raise ValueError(f"--people: expected counts in 1..10, got {bad}")
    report = scaling_benchmark(args.repeats, args.people, args.cameras, args.spaces, args.cubes,
                               (True, False) if args.fp32 else (True,))
    print(f"Scaling, Rust geometry, median of {args.repeats} frames per case, load average "
          f"{report['load_average_before'][0]:.2f} -> {report['load_average_after'][0]:.2f}")
    print(format_scaling(report))
    write_json(report, args.json)
    return 0
