"""``fastervoxelpose bench voxelpose``: the VoxelPose (ECCV 2020) baseline on the same inputs and
machine as Faster VoxelPose (docs/METHOD.md §15), untrained weights (timing only).

* CPN: the whole-space volume (J, 80, 80, 20) -> V2VNet(J -> 1) -> root cube; 3x3x3 max-pool NMS;
  the top 10 cells -> proposals.
* PRN: for each of P proposals a 64^3 cube over 2 m centred on the proposal (its sampling grid
  recomputed for every proposal, as VoxelPose does) -> V2VNet(J -> J) -> soft-argmax over the
  cube's world grid.

V2VNet is the 3D analogue of the Faster VoxelPose 2D trunk: Basic3D(J -> 16, k7), Res3D(16 -> 32),
a 3D encoder-decoder with widths 32/64/128 and two max-pool-2 stages, and a 1x1x1 output conv.
Geometry: the root volume from the Rust core (its cached table, which favours VoxelPose), the
person cubes from the torch ``grid_sample`` reference with VoxelPose's visibility-weighted mean.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..core.cameras import CameraRig
from ..core.config import ModelConfig
from ..core.space import Space
from ..volume import VolumeBuilder
from .common import (check_run_arguments, flushes_denormals, hardware, load_average, panoptic_rig, scene_heatmaps,
                     scene_poses, write_json)
from .end_to_end import FrameRunner, panoptic_model

__all__ = ["V2VNet", "VoxelPoseBaseline", "voxelpose_benchmark"]


class _Basic3d(nn.Sequential):
    def __init__(self, cin: int, cout: int, k: int):
        super().__init__(nn.Conv3d(cin, cout, k, padding=(k - 1) // 2), nn.BatchNorm3d(cout), nn.ReLU(inplace=True))


class _Res3d(nn.Module):
    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.body = nn.Sequential(nn.Conv3d(cin, cout, 3, padding=1), nn.BatchNorm3d(cout), nn.ReLU(inplace=True),
                                  nn.Conv3d(cout, cout, 3, padding=1), nn.BatchNorm3d(cout))
        self.skip: nn.Module = nn.Identity() if cin == cout else nn.Sequential(nn.Conv3d(cin, cout, 1),
                                                                               nn.BatchNorm3d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.body(x) + self.skip(x))


class _Up3d(nn.Sequential):
    def __init__(self, cin: int, cout: int):
        super().__init__(nn.ConvTranspose3d(cin, cout, 2, stride=2), nn.BatchNorm3d(cout), nn.ReLU(inplace=True))


class _EncoderDecoder3d(nn.Module):
    def __init__(self, w: int = 32):
        super().__init__()
        self.skip1 = _Res3d(w, w)
        self.down1 = nn.Sequential(nn.MaxPool3d(2), _Res3d(w, 2 * w))
        self.skip2 = _Res3d(2 * w, 2 * w)
        self.down2 = nn.Sequential(nn.MaxPool3d(2), _Res3d(2 * w, 4 * w))
        self.middle = nn.Sequential(_Res3d(4 * w, 4 * w), _Res3d(4 * w, 4 * w))
        self.up2 = _Up3d(4 * w, 2 * w)
        self.decode1 = _Res3d(2 * w, 2 * w)
        self.up1 = _Up3d(2 * w, w)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skip1 = self.skip1(x)
        x = self.down1(x)
        skip2 = self.skip2(x)
        x = self.up2(self.middle(self.down2(x))) + skip2
        return self.up1(self.decode1(x)) + skip1


class V2VNet(nn.Module):
    """VoxelPose's V2V network: ``(B, J, X, Y, Z)`` -> ``(B, out, X, Y, Z)``, sizes divisible by 4;
    weights ~ N(0, 0.001), biases 0 (VoxelPose's initialisation)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.body = nn.Sequential(_Basic3d(in_channels, 16, 7), _Res3d(16, 32), _EncoderDecoder3d(32),
                                  nn.Conv3d(32, out_channels, 1))
        for m in self.modules():
            if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d)):
                nn.init.normal_(m.weight, std=0.001)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


def _timed(totals: dict[str, float], name: str) -> contextlib.AbstractContextManager[None]:
    @contextlib.contextmanager
    def section() -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            totals[name] = totals.get(name, 0.0) + 1e3 * (time.perf_counter() - start)
    return section()


class VoxelPoseBaseline:
    """VoxelPose inference on one frame, with the Faster VoxelPose model's space, cube and rig.

    Args:
        config: the space, heatmap geometry, cube size/voxels, joints and max people.
        rig: the cameras.
        people: PRN runs on this many best proposals (the workload, whatever the untrained CPN
            scores).
        bf16: bfloat16 autocast around the 3D CNNs (channels-last-3d).
    """

    def __init__(self, config: ModelConfig, rig: CameraRig, people: int, bf16: bool = False, seed: int = 0):
        torch.manual_seed(seed)
        self.config, self.rig, self.people, self.bf16 = config, rig, people, bf16
        j = config.num_joints
        self.root_net = V2VNet(j, 1).eval()
        self.pose_net = V2VNet(j, j).eval()
        if bf16:
            self.root_net.to(memory_format=torch.channels_last_3d)
            self.pose_net.to(memory_format=torch.channels_last_3d)
        self.volume = VolumeBuilder(rig, config.space, config.heatmap_geometry, aggregation="visible", backend="rust")

    def _cnn(self, net: nn.Module, x: torch.Tensor) -> torch.Tensor:
        if not self.bf16:
            return net(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return net(x.contiguous(memory_format=torch.channels_last_3d)).float()

    @torch.inference_mode()
    def run(self, heatmaps_cl: np.ndarray, heatmaps_cf: torch.Tensor, totals: dict[str, float]) -> np.ndarray:
        """``(P, J, 3)`` poses; ``totals`` gets the time per module (ms)."""
        cfg = self.config
        space = cfg.space
        with _timed(totals, "root volume (Rust)"):
            volume = torch.from_numpy(self.volume.volume(heatmaps_cl))[None]  # (1, J, X, Y, Z)
        with _timed(totals, "CPN V2V 3D-CNN"):
            root_cube = self._cnn(self.root_net, volume)[0, 0]
        with _timed(totals, "proposals (3x3x3 NMS, top-10)"):
            pooled = F.max_pool3d(root_cube[None, None], 3, stride=1, padding=1)[0, 0]
            kept = torch.where(root_cube == pooled, root_cube, torch.full_like(root_cube, float("-inf")))
            flat = kept.flatten().topk(cfg.max_people).indices[: self.people]
            nx, ny, nz = space.voxels
            index = torch.stack([flat // (ny * nz), (flat // nz) % ny, flat % nz], dim=-1).double().numpy()
            centres = np.asarray(space.origin_mm) + index * np.asarray(space.spacing_mm)
        n = cfg.cube_voxels
        poses = []
        for centre in centres:
            cube_space = Space((cfg.cube_size_mm,) * 3, (float(centre[0]), float(centre[1]), float(centre[2])), (n, n, n))
            with _timed(totals, "person cubes (grid_sample, grid per proposal)"):
                builder = VolumeBuilder(self.rig, cube_space, cfg.heatmap_geometry, aggregation="visible",
                                        backend="torch")
                cube = builder.volume(heatmaps_cf)[None]  # (1, J, n, n, n)
            with _timed(totals, "PRN V2V 3D-CNN"):
                maps = self._cnn(self.pose_net, cube)[0]  # (J, n, n, n)
            with _timed(totals, "soft-argmax"):
                probs = torch.softmax(cfg.beta * maps.flatten(1), dim=-1).reshape(maps.shape)
                grid = torch.from_numpy(cube_space.voxel_centres().reshape(-1, 3)).float()  # (n^3, 3)
                poses.append((probs.flatten(1) @ grid).numpy())
        return np.stack(poses)


@dataclass
class BaselineRow:
    precision: str
    voxelpose_ms: float
    voxelpose_frames: int
    faster_ms: float
    faster_frames: int
    breakdown_ms: dict[str, float]

    @property
    def ratio(self) -> float:
        return self.voxelpose_ms / self.faster_ms


@flushes_denormals
def voxelpose_benchmark(repeats: int = 2, people: int = 4, faster_repeats: int = 20,
                        precisions: tuple[str, ...] = ("fp32", "bf16"), cube_voxels: int = 64) -> dict[str, Any]:
    """VoxelPose and Faster VoxelPose (Rust geometry) in the Panoptic setting, alternately."""
    load_before = load_average()
    model, what = panoptic_model(cube_voxels)
    rig = panoptic_rig()
    truth = scene_poses(people)
    heatmaps = scene_heatmaps(rig, model.config.heatmap_geometry, truth)
    heatmaps_cf = torch.from_numpy(np.ascontiguousarray(heatmaps.transpose(0, 3, 1, 2)))
    rows = []
    for precision in precisions:
        bf16 = precision == "bf16"
        vp = VoxelPoseBaseline(model.config, rig, people, bf16=bf16)
        fvp = FrameRunner(model, rig, geometry="rust", bf16=bf16, people=people)
        x = fvp.prepare(heatmaps)
        vp.run(heatmaps, heatmaps_cf, {})  # warm-up
        for _ in range(3):
            fvp.run(x)
        vp_times, fvp_times, parts = [], [], []
        for r in range(repeats):
            totals: dict[str, float] = {}
            start = time.perf_counter()
            vp.run(heatmaps, heatmaps_cf, totals)
            vp_times.append(1e3 * (time.perf_counter() - start))
            parts.append(totals)
            for _ in range(max(1, faster_repeats // repeats)):
                start = time.perf_counter()
                fvp.run(x)
                fvp_times.append(1e3 * (time.perf_counter() - start))
        breakdown = {k: statistics.median(p[k] for p in parts) for k in parts[0]}
        rows.append(BaselineRow(precision, statistics.median(vp_times), len(vp_times), statistics.median(fvp_times),
                                len(fvp_times), breakdown))
    return {"suite": "voxelpose", "setting": {"people": people, "cube": f"{cube_voxels}^3", "space": "80x80x20",
                                              "faster_voxelpose_model": what,
                                              "voxelpose_model": "untrained V2VNet root and pose nets (timing only)"},
            "hardware": hardware(), "load_average_before": list(load_before), "load_average_after": list(load_average()),
            "rows": [r.__dict__ | {"ratio": r.ratio} for r in rows]}


def format_voxelpose(report: dict[str, Any]) -> str:
    lines = ["| precision | VoxelPose ms | frames | Faster VoxelPose ms | frames | ratio |", "|---|---:|---:|---:|---:|---:|"]
    for r in report["rows"]:
        lines.append(f"| {r['precision']} | {r['voxelpose_ms']:.0f} | {r['voxelpose_frames']} | {r['faster_ms']:.1f} | "
                     f"{r['faster_frames']} | **{r['ratio']:.1f}x** |")
    lines += ["", "VoxelPose per module (ms, median):", "",
              "| module | " + " | ".join(r["precision"] for r in report["rows"]) + " |",
              "|---|" + "---:|" * len(report["rows"])]
    for key in report["rows"][0]["breakdown_ms"]:
        lines.append(f"| {key} | " + " | ".join(f"{r['breakdown_ms'][key]:.1f}" for r in report["rows"]) + " |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=2, help="timed VoxelPose frames per precision (seconds each)")
    parser.add_argument("--faster-repeats", type=int, default=20, help="timed Faster VoxelPose frames per precision")
    parser.add_argument("--people", type=int, default=4, help="proposals run by the pose network")
    parser.add_argument("--cube-voxels", type=int, default=64, help="person cube voxels per axis (64: VoxelPose's)")
    parser.add_argument("--precision", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    parser.add_argument("--json", help="also write the report to this JSON file")


def run(args: argparse.Namespace) -> int:
    check_run_arguments(args.repeats, args.people)
    report = voxelpose_benchmark(args.repeats, args.people, args.faster_repeats, tuple(args.precision), args.cube_voxels)
    print(f"VoxelPose (untrained V2V root + pose nets) vs Faster VoxelPose (Rust geometry), {args.people} people, "
          f"{args.cube_voxels}^3 cubes, load average {report['load_average_before'][0]:.2f} -> "
          f"{report['load_average_after'][0]:.2f}")
    print(format_voxelpose(report))
    write_json(report, args.json)
    return 0
