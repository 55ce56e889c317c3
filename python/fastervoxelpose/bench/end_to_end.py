"""``fastervoxelpose bench e2e``: heatmaps in, poses out, one frame at a time (batch 1, the 2D
backbone excluded, the sampling tables built once beforehand), with a per-module breakdown like
the paper's.

:class:`FrameRunner` runs the inference path of :class:`~fastervoxelpose.models.FasterVoxelPose`
stage by stage with a timing point between stages (synchronising CUDA there when the model is on a
GPU). It uses the model's own networks and operations; ``people=None`` keeps the model's own
validity rule and gives exactly ``model(...)``'s poses (``tests/bench/test_bench.py`` checks that);
``people=P`` runs the joint network on the P best-scoring proposals whatever their score, so that
the workload is P people even with a weak detector (the timing then does not depend on the
shipped model's recall).

Variants measured in the same run, interleaved round by round so that load changes on a shared
machine hit them alike: Rust geometry and the torch ``grid_sample`` reference geometry, each with
fp32 and bf16 CNNs.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import statistics
import threading
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterator, Literal, Sequence

import numpy as np
import torch

from ..core.cameras import CameraRig
from ..core.config import ModelConfig
from ..core.threading_defaults import long_spin_note, spin_setting
from ..models import FasterVoxelPose
from ..models.losses import gather_cells
from ..models.ops import PLANE_AXES, fuse_planes, soft_argmax_2d
from ..models.proposals import height_from_heatmap, proposal_scores, proposal_xy, top_k_peaks
from ..volume import VolumeBuilder
from .common import (check_run_arguments, flushes_denormals, hardware, load_average, nearest_poses, panoptic_rig,
                     scene_heatmaps, scene_poses, write_json)

__all__ = ["STAGES", "Sections", "FrameResult", "FrameRunner", "panoptic_model", "benchmark_model", "e2e_benchmark", "pose_difference_mm",
           "gt_mpjpe_mm", "run_pipelined"]

#: The per-module breakdown, in pipeline order (the paper's modules plus the host/device copies).
STAGES = ("prepare heatmaps", "bird's-eye map", "HDN 2D", "proposals", "columns + HDN 1D", "person planes", "JLN", "fusion", "transfers")

GeometryBackend = Literal["rust", "torch"]


class Sections:
    """Wall time per stage, accumulated over the frames run with it; ``sync`` (CUDA) is called at
    every boundary so that asynchronous kernels are charged to their own stage."""

    def __init__(self, enabled: bool = True, sync: Callable[[], None] | None = None):
        self.enabled = enabled
        self.sync = sync
        self.totals: dict[str, float] = defaultdict(float)

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        if not self.enabled:
            yield
            return
        if self.sync is not None:
            self.sync()
        start = time.perf_counter()
        try:
            yield
        finally:
            if self.sync is not None:
                self.sync()
            self.totals[name] += 1e3 * (time.perf_counter() - start)


@dataclass
class FrameResult:
    """The people found in one frame (P of them), on the CPU."""

    poses: np.ndarray  # (P, J, 3) world mm
    roots: np.ndarray  # (P, 3)
    boxes_mm: np.ndarray  # (P, 2)
    scores: np.ndarray  # (P,)


def panoptic_model(cube_voxels: int = 64, name: str = "panoptic") -> tuple[FasterVoxelPose, str]:
    """The shipped Panoptic model's weights in a model with ``cube_voxels`` person cubes (the
    networks are fully convolutional, so the same weights run at any cube size), or an untrained
    Panoptic-preset model when the weights are not installed. Returns the model and what it is."""
    from ..runtime.zoo import available_models, load_model

    if name in available_models():
        shipped = load_model(name)
        model = FasterVoxelPose(replace(shipped.config, cube_voxels=cube_voxels))
        model.load_state_dict(shipped.state_dict())
        what = f"shipped '{name}' weights (trained at {shipped.config.cube_voxels}^3), run at {cube_voxels}^3"
    else:
        from ..core.geometry import HeatmapGeometry
        from ..core.space import Space

        config = ModelConfig(space=Space((8000.0, 8000.0, 2000.0), (0.0, -500.0, 800.0), (80, 80, 20)),
                             heatmap_geometry=HeatmapGeometry.letterbox((1920, 1080), (960, 512), (240, 128)),
                             cube_voxels=cube_voxels)
        model = FasterVoxelPose(config)
        what = f"UNTRAINED Panoptic-preset model (no shipped '{name}' weights installed), {cube_voxels}^3"
    return model.eval(), what


class FrameRunner:
    """One model, one rig, one geometry backend and precision, run a frame at a time.

    Args:
        model: the model (copied; the original is left as it is).
        rig: the cameras of the heatmaps' view axis.
        geometry: ``"rust"`` (the CPU core; heatmaps channel-last on the CPU) or ``"torch"``
            (``grid_sample`` on the model's device; heatmaps channel-first there).
        bf16: bfloat16 autocast around the 2D CNNs (:meth:`FasterVoxelPose.optimize_for_inference`).
        people: run the joint network on this many best-scoring proposals (None: the model's
            own ``score > min_score`` rule).
        device: where the CNNs run.
    """

    def __init__(self, model: FasterVoxelPose, rig: CameraRig, *, geometry: GeometryBackend = "rust",
                 bf16: bool = False, people: int | None = None, device: str | torch.device = "cpu"):
        if geometry not in ("rust", "torch"):
            raise ValueError(f"geometry: expected 'rust' or 'torch', got {geometry!r}")
        cfg = model.config
        if people is not None and not 1 <= people <= cfg.max_people:
            raise ValueError(f"people: expected 1..{cfg.max_people} (the model's max_people) or None, got {people}")
        self.device = torch.device(device)
        self.model = copy.deepcopy(model).to(self.device).optimize_for_inference(bf16=bf16)
        self.config, self.rig, self.geometry, self.bf16, self.people = cfg, rig, geometry, bf16, people
        self.builder = VolumeBuilder(rig, cfg.space, cfg.heatmap_geometry, aggregation=cfg.aggregation,
                                     backend=geometry)
        self._origin = torch.as_tensor(cfg.space.origin_mm, dtype=torch.float32, device=self.device)
        self._spacing = torch.as_tensor(cfg.space.spacing_mm, dtype=torch.float32, device=self.device)

    @property
    def name(self) -> str:
        return f"{self.geometry} geometry, {'bf16' if self.bf16 else 'fp32'} CNNs"

    def sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def prepare(self, heatmaps_cl: np.ndarray) -> Any:
        """The frame's heatmaps as the 2D backbone would hand them over: ``(V, H, W, J)`` float32
        numpy for Rust geometry on the CPU, a ``(V, J, H, W)`` tensor on the device otherwise (also
        for Rust geometry with a GPU model: the copy to the host is then part of every frame)."""
        if self.geometry == "rust" and self.device.type == "cpu":
            return np.ascontiguousarray(heatmaps_cl, dtype=np.float32)
        return torch.from_numpy(np.ascontiguousarray(heatmaps_cl.transpose(0, 3, 1, 2))).to(self.device)

    @torch.inference_mode()
    def run(self, heatmaps: Any, sections: Sections | None = None) -> FrameResult:
        sec = sections if sections is not None else Sections(enabled=False)
        cfg, dev, model, builder = self.config, self.device, self.model, self.builder
        k, j = cfg.max_people, cfg.num_joints
        hm: Any
        with sec("transfers"):
            if self.geometry == "rust" and isinstance(heatmaps, torch.Tensor):
                # GPU backbone -> CPU geometry: channel-last on the device, then one copy
                hm = heatmaps.permute(0, 2, 3, 1).contiguous().cpu().numpy()
            else:
                hm = heatmaps
        if hasattr(builder, "prepare"):
            with sec("prepare heatmaps"):  # checked and converted once for the frame's three kernels
                hm = builder.prepare(hm)
        with sec("bird's-eye map"):
            bev = builder.bev(hm)
        with sec("transfers"):
            bev_t = torch.as_tensor(bev)[None].to(dev)
        with sec("HDN 2D"):
            det = model._run(model.birds_eye, model.detector_input(bev_t, builder))
        with sec("proposals"):
            peaks = top_k_peaks(det.heatmap.float(), k)
        with sec("transfers"):
            cells = peaks.cells[0].cpu().numpy()
        with sec("columns + HDN 1D"):
            columns = torch.as_tensor(builder.columns(hm, cells)).to(dev)  # (K, J, Z)
            height_maps = model._run(model.height, columns).float()
            z_bin, z_peak = height_from_heatmap(height_maps, cfg.height_refinement)
        with sec("proposals"):
            offset_map = None if det.offset is None else det.offset.float()
            xy_bin = proposal_xy(det.heatmap.float(), peaks.cells, offset_map, cfg.root_refinement)
            roots = self._origin + torch.cat([xy_bin[0], z_bin[:, None]], dim=-1) * self._spacing  # (K, 3)
            scores = proposal_scores(peaks.values[0], peaks.is_peak[0], z_peak)
            boxes_mm = gather_cells(det.size.float(), peaks.cells)[0].clamp(min=0.0) * cfg.cube_size_mm
            if self.people is None:
                idx = torch.nonzero(peaks.is_peak[0] & (scores > cfg.min_score)).flatten()
            else:
                idx = torch.topk(scores, self.people).indices
        with sec("transfers"):
            centres_np = roots[idx].cpu().double().numpy()
            boxes_np = boxes_mm[idx].cpu().double().numpy()
            scores_np = scores[idx].cpu().numpy()
        if len(idx) == 0:
            empty = np.zeros((0, j, 3), np.float32)
            return FrameResult(empty, centres_np.astype(np.float32), boxes_np.astype(np.float32), scores_np)
        with sec("person planes"):
            result = builder.person_planes(hm, centres_np, boxes_np, cube_size_mm=cfg.cube_size_mm,
                                           cube_voxels=cfg.cube_voxels, clip_to_space=cfg.clip_cubes_to_space)
        with sec("transfers"):
            planes = torch.as_tensor(result.planes).to(dev)  # (P, 3, J, N, N)
            origins = torch.as_tensor(result.origins, dtype=torch.float32).to(dev)
        p = planes.shape[0]
        with sec("JLN"):
            maps = model._run(model.plane_net, planes.flatten(0, 1)).float()
            index, _ = soft_argmax_2d(maps, cfg.beta)
            weights = model._run(model.weight_net, maps).float().reshape(p, 3, j)
        with sec("fusion"):
            plane_origin = torch.stack([origins[:, list(pair)] for pair in PLANE_AXES], dim=1)
            coords = plane_origin[:, :, None, :] + index.reshape(p, 3, j, 2) * float(result.spacing_mm)
            fused = fuse_planes(coords, weights)
        with sec("transfers"):
            poses = fused.cpu().numpy()
        return FrameResult(poses, centres_np.astype(np.float32), boxes_np.astype(np.float32), scores_np)


def pose_difference_mm(a: FrameResult, b: FrameResult) -> tuple[float, int]:
    """Mean per-joint distance between the people of two results, each person of ``a`` paired
    with the person of ``b`` whose root is nearest; and how many of those roots are more than
    50 mm apart (a different proposal, not a round-off)."""
    if len(a.poses) == 0 or len(b.poses) == 0:
        return (0.0, 0) if len(a.poses) == len(b.poses) else (float("inf"), max(len(a.poses), len(b.poses)))
    d_roots = np.linalg.norm(a.roots[:, None] - b.roots[None], axis=-1)
    nearest = d_roots.argmin(1)
    moved = int((d_roots[np.arange(len(nearest)), nearest] > 50.0).sum())
    return float(np.linalg.norm(a.poses - b.poses[nearest], axis=-1).mean()), moved


def gt_mpjpe_mm(result: FrameResult, truth: np.ndarray) -> float:
    """MPJPE of every ground-truth person against its nearest predicted pose (mm)."""
    if len(result.poses) == 0:
        return float("inf")
    return float(nearest_poses(truth, result.poses)[0].mean())


@dataclass
class VariantReport:
    name: str
    geometry: str
    precision: str
    frames: int
    median_ms: float
    min_ms: float
    fps: float
    breakdown_ms: dict[str, float]
    people_run: int
    gt_mpjpe_mm: float
    times_ms: list[float] = field(default_factory=list)


def _interleaved(runners: Sequence[FrameRunner], inputs: Sequence[Any], repeats: Sequence[int], rounds: int,
                 warmup: int) -> tuple[list[list[float]], list[dict[str, float]]]:
    """Frame times of each runner, and the median per-stage breakdown (frames run with timing
    points, separate from the timed frames), measured round-robin over ``rounds``."""
    for runner, x in zip(runners, inputs):
        for _ in range(warmup):
            runner.run(x)
    times: list[list[float]] = [[] for _ in runners]
    stages: list[dict[str, list[float]]] = [defaultdict(list) for _ in runners]
    for r in range(rounds):
        for i, (runner, x) in enumerate(zip(runners, inputs)):
            n = max(1, repeats[i] // rounds + (1 if r < repeats[i] % rounds else 0))
            for _ in range(n):
                runner.sync()
                start = time.perf_counter()
                runner.run(x)
                runner.sync()
                times[i].append(1e3 * (time.perf_counter() - start))
            sections = Sections(sync=runner.sync if runner.device.type == "cuda" else None)
            runner.run(x, sections)
            for name in STAGES:
                stages[i][name].append(sections.totals.get(name, 0.0))
    return times, [{name: statistics.median(v[name]) for name in STAGES} for v in stages]


def benchmark_model(model: FasterVoxelPose, rig: CameraRig, heatmaps_cl: np.ndarray, truth: np.ndarray | None, *,
                    variants: Sequence[tuple[GeometryBackend, bool]], people: int | None, repeats: Sequence[int],
                    rounds: int = 3, warmup: int = 2, device: str = "cpu") -> list[VariantReport]:
    """Times each ``(geometry, bf16)`` variant on the same frame; see :func:`_interleaved`."""
    runners = [FrameRunner(model, rig, geometry=g, bf16=b, people=people, device=device) for g, b in variants]
    inputs = [r.prepare(heatmaps_cl) for r in runners]
    times, breakdowns = _interleaved(runners, inputs, repeats, rounds, warmup)
    reports = []
    for runner, x, t, parts in zip(runners, inputs, times, breakdowns):
        result = runner.run(x)
        med = statistics.median(t)
        reports.append(VariantReport(runner.name, runner.geometry, "bf16" if runner.bf16 else "fp32", len(t), med,
                                     min(t), 1e3 / med, parts, len(result.poses),
                                     gt_mpjpe_mm(result, truth) if truth is not None else float("nan"), t))
        setattr(reports[-1], "_result", result)
    return reports


def run_pipelined(runner: FrameRunner, inputs: Sequence[Any], in_flight: int = 2) -> tuple[float, list[FrameResult]]:
    """Runs the frames with ``in_flight`` of them in progress at once (one worker thread each,
    each with its own CUDA stream on a GPU): Rust geometry of one frame (it releases the GIL)
    overlaps the CNNs of another. Returns the wall time per frame (ms) and the results in order."""
    if in_flight < 1:
        raise ValueError(f"in_flight: expected at least 1, got {in_flight}")
    local = threading.local()

    def work(x: Any) -> FrameResult:
        if runner.device.type != "cuda":
            return runner.run(x)
        if not hasattr(local, "stream"):
            local.stream = torch.cuda.Stream(runner.device)
        with torch.cuda.stream(local.stream):
            result = runner.run(x)
        local.stream.synchronize()
        return result

    runner.sync()
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=in_flight) as pool:
        results = list(pool.map(work, inputs))
    runner.sync()
    return 1e3 * (time.perf_counter() - start) / len(inputs), results


@flushes_denormals
def e2e_benchmark(repeats: int = 40, people: int = 4, rounds: int = 4, torch_repeats: int | None = None,
                  device: str = "cpu", pipelined_frames: int = 0, cube_voxels: int = 64) -> dict[str, Any]:
    """The Panoptic-setting end-to-end benchmark; returns the JSON-ready report."""
    load_before = load_average()
    model, what = panoptic_model(cube_voxels)
    rig = panoptic_rig()
    truth = scene_poses(people)
    heatmaps = scene_heatmaps(rig, model.config.heatmap_geometry, truth)
    torch_repeats = torch_repeats if torch_repeats is not None else max(rounds, repeats // 4)
    variants: list[tuple[GeometryBackend, bool]] = [("rust", False), ("rust", True), ("torch", False), ("torch", True)]
    reports = benchmark_model(model, rig, heatmaps, truth, variants=variants, people=people,
                              repeats=[repeats, repeats, torch_repeats, torch_repeats], rounds=rounds, device=device)
    by = {(r.geometry, r.precision): r for r in reports}
    res = {key: getattr(r, "_result") for key, r in by.items()}
    accuracy = {}
    for name, a, b in (("bf16 vs fp32 (rust geometry)", ("rust", "bf16"), ("rust", "fp32")),
                       ("rust vs torch geometry (fp32)", ("rust", "fp32"), ("torch", "fp32")),
                       ("rust vs torch geometry (bf16)", ("rust", "bf16"), ("torch", "bf16"))):
        diff, moved = pose_difference_mm(res[a], res[b])
        accuracy[name] = {"mean_joint_difference_mm": diff, "different_proposals": moved}
    accuracy["gt MPJPE fp32 - bf16 (rust)"] = {"difference_mm": by[("rust", "bf16")].gt_mpjpe_mm
                                               - by[("rust", "fp32")].gt_mpjpe_mm}
    pipelined = None
    if pipelined_frames > 0:
        runner = FrameRunner(model, rig, geometry="rust", bf16=True, people=people, device=device)
        x = runner.prepare(heatmaps)
        serial_ms, _ = run_pipelined(runner, [x] * pipelined_frames, in_flight=1)
        overlapped_ms, _ = run_pipelined(runner, [x] * pipelined_frames, in_flight=2)
        pipelined = {"variant": runner.name, "frames": pipelined_frames, "serial_ms_per_frame": serial_ms,
                     "two_in_flight_ms_per_frame": overlapped_ms}
    return {"suite": "e2e", "setting": {"rig": "CMU Panoptic 160906 HD 00_03 00_06 00_12 00_13 00_23",
                                        "heatmaps": "5 x 240x128 x 15 joints", "space": "8x8x2 m, 80x80x20",
                                        "cube": f"{model.config.cube_voxels}^3 over 2 m", "people": people,
                                        "batch": 1, "model": what, "device": device},
            "hardware": hardware(), "load_average_before": list(load_before), "load_average_after": list(load_average()),
            "variants": [{k: v for k, v in r.__dict__.items() if not k.startswith("_")} for r in reports],
            "ratios": {"torch / rust geometry, fp32": by[("torch", "fp32")].median_ms / by[("rust", "fp32")].median_ms,
                       "torch / rust geometry, bf16": by[("torch", "bf16")].median_ms / by[("rust", "bf16")].median_ms,
                       "fp32 / bf16 (rust)": by[("rust", "fp32")].median_ms / by[("rust", "bf16")].median_ms},
            "accuracy": accuracy, "pipelined": pipelined}


def format_e2e(report: dict[str, Any]) -> str:
    variants = report["variants"]
    lines = ["| module | " + " | ".join(v["name"] for v in variants) + " |",
             "|---|" + "---:|" * len(variants)]
    for stage in STAGES:
        lines.append(f"| {stage} | " + " | ".join(f"{v['breakdown_ms'][stage]:.2f}" for v in variants) + " |")
    lines.append("| **total (median, ms)** | " + " | ".join(f"**{v['median_ms']:.1f}**" for v in variants) + " |")
    lines.append("| min (ms) | " + " | ".join(f"{v['min_ms']:.1f}" for v in variants) + " |")
    lines.append("| frames per second (median) | " + " | ".join(f"{v['fps']:.1f}" for v in variants) + " |")
    lines.append("| timed frames | " + " | ".join(str(v["frames"]) for v in variants) + " |")
    out = ["\n".join(lines), ""]
    out += [f"* {k}: {v:.2f}x" for k, v in report["ratios"].items()]
    for name, acc in report["accuracy"].items():
        out.append(f"* {name}: " + ", ".join(f"{k.replace('_', ' ')} {v:.3f}" if isinstance(v, float) else
                                             f"{k.replace('_', ' ')} {v}" for k, v in acc.items()))
    out.append("* MPJPE against the scene's ground truth: " + ", ".join(
        f"{v['name']} {v['gt_mpjpe_mm']:.1f} mm" for v in variants))
    if report.get("pipelined"):
        p = report["pipelined"]
        out.append(f"* pipelined ({p['variant']}, {p['frames']} frames): serial {p['serial_ms_per_frame']:.1f} ms/frame, "
                   f"two frames in flight {p['two_in_flight_ms_per_frame']:.1f} ms/frame")
    return "\n".join(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=40, help="timed frames per Rust variant (median reported)")
    parser.add_argument("--torch-repeats", type=int, help="timed frames per torch-geometry variant (repeats/4)")
    parser.add_argument("--rounds", type=int, default=4, help="round-robin rounds over the variants")
    parser.add_argument("--people", type=int, default=4, help="people in the scene and proposals run by the JLN")
    parser.add_argument("--cube-voxels", type=int, default=64, help="JLN cube voxels per axis (the paper: 64)")
    parser.add_argument("--device", default="cpu", help="where the CNNs run: cpu or cuda")
    parser.add_argument("--pipelined-frames", type=int, default=0,
                        help="also time Rust geometry + CNNs with two frames in flight over this many frames")
    parser.add_argument("--json", help="also write the report to this JSON file")


def run(args: argparse.Namespace) -> int:
    check_run_arguments(args.repeats, args.people)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device: {args.device} asked for, but torch sees no CUDA device")
    if note := long_spin_note("a frame 2-10x"):
        print(note)
    report = e2e_benchmark(args.repeats, args.people, args.rounds, args.torch_repeats, args.device,
                           args.pipelined_frames, args.cube_voxels)
    print(f"End to end, Panoptic setting, {args.people} people, batch 1, backbone excluded; {report['setting']['model']}")
    hw = report["hardware"]
    print(f"Machine: {hw['cpu']}, {hw['logical_cores']} cores, torch {hw['torch']} ({hw['torch_threads']} threads), "
          f"{spin_setting()}, load average {report['load_average_before'][0]:.2f} -> "
          f"{report['load_average_after'][0]:.2f}")
    print(f"Rust kernels: SIMD path {hw['rust_simd']}")
    print(format_e2e(report))
    write_json(report, args.json)
    return 0
