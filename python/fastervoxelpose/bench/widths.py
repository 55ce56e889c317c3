"""``fastervoxelpose bench widths``: the CPU-sized network study's cost side. For the reference
networks and narrower ones (``ModelConfig.detector_width`` / ``joint_width``), at 32^3 and 64^3
person cubes: parameters, MACs, and the milliseconds of the networks alone, for inference (eval
mode, fp32) and for a training step (forward + backward in train mode), on the universal model's
shapes (COCO-17 with the coverage input, an 80 x 80 x 20 space, ``--people`` people). The
variants are timed interleaved, repeat by repeat, and reported as ratios to the reference
(32-wide, 32^3: the shipped models). Accuracy needs training; see docs/MODEL_ZOO.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass
from typing import Any, Callable

import torch

from ..core.config import ModelConfig
from ..models import FasterVoxelPose
from .common import hardware, load_average, write_json
from .scaling import count_macs, count_parameters

__all__ = ["Variant", "VARIANTS", "variant_inputs", "widths_benchmark", "format_widths"]


@dataclass(frozen=True)
class Variant:
    detector_width: int
    joint_width: int
    cube_voxels: int

    @property
    def label(self) -> str:
        return f"detector {self.detector_width}, joint {self.joint_width}, {self.cube_voxels}^3"


VARIANTS = (Variant(32, 32, 32), Variant(32, 16, 32), Variant(16, 32, 32), Variant(16, 16, 32),
            Variant(32, 32, 64), Variant(32, 16, 64), Variant(16, 16, 64))


def _model(v: Variant) -> FasterVoxelPose:
    return FasterVoxelPose(ModelConfig.shelf(cube_voxels=v.cube_voxels, detector_width=v.detector_width,
                                             joint_width=v.joint_width, coverage_input=True))


def variant_inputs(v: Variant, people: int) -> dict[str, torch.Tensor]:
    """The networks' inputs for one frame: the bird's-eye maps, 10 height columns, the people's planes."""
    cfg = _model(v).config
    nx, ny, nz = cfg.space.voxels
    torch.manual_seed(0)
    return {"bev": torch.rand(1, cfg.detector_channels, nx, ny), "columns": torch.rand(10, cfg.num_joints, nz),
            "planes": torch.rand(3 * people, cfg.num_joints, v.cube_voxels, v.cube_voxels)}


def _networks(model: FasterVoxelPose, x: dict[str, torch.Tensor]) -> torch.Tensor:
    det = model.birds_eye(x["bev"])
    maps = model.plane_net(x["planes"])
    return det.heatmap.sum() + det.size.sum() + model.height(x["columns"]).sum() + maps.sum() \
        + model.weight_net(maps).sum()


def _timers(v: Variant, people: int) -> dict[str, Callable[[], Any]]:
    model, x = _model(v), variant_inputs(v, people)
    inference = _model(v).eval()

    def infer() -> None:
        with torch.inference_mode():
            _networks(inference, x)

    def train() -> None:
        model.zero_grad(set_to_none=True)
        _networks(model.train(), x).backward()

    return {"inference": infer, "training": train}


def widths_benchmark(people: int = 4, repeats: int = 5, variants: tuple[Variant, ...] = VARIANTS) -> dict[str, Any]:
    """Parameters, MACs and median milliseconds of every variant (see the module docstring)."""
    torch.set_num_threads(1)
    rows = []
    for v in variants:
        model, x = _model(v).eval(), variant_inputs(v, people)
        model.weight_net.train()  # its eval path is functional convolutions that hooks do not see
        rows.append({"variant": v.label, **v.__dict__,
                     "parameters": count_parameters(model),
                     "hdn_macs": count_macs(model.birds_eye, x["bev"]) + count_macs(model.height, x["columns"]),
                     "jln_macs": count_macs(model.plane_net, x["planes"])
                     + count_macs(model.weight_net, torch.zeros_like(x["planes"])),
                     "times_ms": {"inference": [], "training": []}})
    timers = [_timers(v, people) for v in variants]
    for t in timers:  # warm-up
        for call in t.values():
            call()
    for _ in range(repeats):
        for row, t in zip(rows, timers):
            for kind, call in t.items():
                start = time.perf_counter()
                call()
                row["times_ms"][kind].append(1e3 * (time.perf_counter() - start))
    for row in rows:
        for kind in ("inference", "training"):
            row[f"{kind}_ms"] = statistics.median(row["times_ms"][kind])
    return {"people": people, "repeats": repeats, "hardware": hardware(), "load_average": load_average(), "rows": rows}


def format_widths(report: dict[str, Any]) -> str:
    rows, ref = report["rows"], report["rows"][0]
    out = [f"networks alone, {report['people']} people, fp32, 1 thread, median of {report['repeats']} interleaved "
           f"repeats, {report['hardware']['cpu']}",
           "| variant | parameters | HDN MACs | JLN MACs | inference ms | x ref | training step ms | x ref |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['variant']} | {r['parameters'] / 1e6:.2f}M | {r['hdn_macs'] / 1e9:.2f}G | "
                   f"{r['jln_macs'] / 1e9:.2f}G | {r['inference_ms']:.0f} | {r['inference_ms'] / ref['inference_ms']:.2f} | "
                   f"{r['training_ms']:.0f} | {r['training_ms'] / ref['training_ms']:.2f} |")
    return "\n".join(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--people", type=int, default=4, help="people in the frame (1-10)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", help="write the report here")


def run(args: argparse.Namespace) -> int:
    from .common import check_run_arguments

    check_run_arguments(args.repeats, args.people)
    report = widths_benchmark(args.people, args.repeats)
    print(format_widths(report))
    write_json(report, args.json)
    return 0
