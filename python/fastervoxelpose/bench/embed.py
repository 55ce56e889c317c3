"""``fastervoxelpose bench embed``: what embedding the Rust volume core costs beyond a float32 frame,
in the Panoptic setting of ``bench volume`` (5 real HD cameras, 240x128 heatmaps, 15 joints,
80x80x20 voxels): the bird's-eye map of a float16 / bfloat16 / float64 frame (converted to float32
on the CPU first) against a float32 one, the conversion alone, a batch against its frames one by
one, and a builder's pickle (its size, and the sampling table rebuilt on unpickling). Medians over
interleaved calls: every case is timed once per round, so that the machine's load hits them alike.
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import time
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np
import torch

from ..core.geometry import HeatmapGeometry
from ..core.kernels import get_num_threads
from ..core.space import Space
from ..volume import VolumeBuilder
from ..volume._inputs import HeatmapInput, as_float32_numpy
from .common import flushes_denormals, machine_summary, panoptic_rig, scene_heatmaps, scene_poses, write_json

#: Frames of the batch case.
BATCH = 4


@dataclass
class EmbedRow:
    case: str
    ms: float
    baseline: str
    baseline_ms: float

    @property
    def ratio(self) -> float:
        return self.ms / self.baseline_ms


def interleaved_medians(calls: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median milliseconds of each call, the calls timed round-robin ``repeats`` times after one
    untimed round."""
    for call in calls.values():
        call()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append((time.perf_counter() - start) * 1e3)
    return {name: statistics.median(t) for name, t in times.items()}


@flushes_denormals
def embed_benchmark(repeats: int = 20) -> tuple[list[EmbedRow], dict[str, Any]]:
    """The rows, and the pickle facts (``pickle_kib``, ``table_mib``)."""
    rig = panoptic_rig()
    geometry = HeatmapGeometry.letterbox((1920, 1080), (960, 512), (240, 128))
    space = Space((8000.0, 8000.0, 2000.0), (0.0, -500.0, 800.0), (80, 80, 20))
    heatmaps = np.ascontiguousarray(scene_heatmaps(rig, geometry, scene_poses(4)), dtype=np.float32)
    builder = VolumeBuilder(rig, space, geometry)
    tensor = torch.from_numpy(heatmaps)
    frames = {"float16 numpy": heatmaps.astype(np.float16), "float64 numpy": heatmaps.astype(np.float64),
              "float16 torch": tensor.half(), "bfloat16 torch": tensor.bfloat16(), "float64 torch": tensor.double()}
    batch = np.stack([heatmaps] * BATCH)
    blob = pickle.dumps(builder)

    calls: dict[str, Callable[[], object]] = {"bev float32": lambda: builder.bev(heatmaps)}
    for name, frame in frames.items():
        calls[f"bev {name}"] = lambda frame=frame: builder.bev(frame)
        frame_input = HeatmapInput(frame, channel_last=True, is_torch=isinstance(frame, torch.Tensor))
        calls[f"convert {name}"] = lambda frame_input=frame_input: as_float32_numpy(frame_input)  # what the builder does
    calls[f"bev batch of {BATCH}"] = lambda: builder.bev(batch)
    calls[f"bev {BATCH} frames one by one"] = lambda: [builder.bev(frame) for frame in batch]
    calls["unpickle (table rebuilt)"] = lambda: pickle.loads(blob)
    calls["build a builder"] = lambda: VolumeBuilder(rig, space, geometry)
    ms = interleaved_medians(calls, repeats)

    rows = [EmbedRow("bird's-eye map, float32 frame", ms["bev float32"], "itself", ms["bev float32"])]
    for name in frames:
        rows.append(EmbedRow(f"bird's-eye map, {name} frame", ms[f"bev {name}"], "float32 frame", ms["bev float32"]))
        rows.append(EmbedRow(f"  conversion alone ({name} -> float32)", ms[f"convert {name}"], "float32 frame",
                             ms["bev float32"]))
    rows.append(EmbedRow(f"bird's-eye maps, batch of {BATCH}", ms[f"bev batch of {BATCH}"], f"{BATCH} frames one by one",
                         ms[f"bev {BATCH} frames one by one"]))
    rows.append(EmbedRow("unpickle a builder (table rebuilt)", ms["unpickle (table rebuilt)"], "building one",
                         ms["build a builder"]))
    return rows, {"pickle_kib": len(blob) / 1024, "table_mib": builder.table_nbytes / 2**20}


def format_rows(rows: list[EmbedRow]) -> str:
    lines = [f"{'case':<50} {'ms':>8}  {'ratio':>6}  baseline", "-" * 90]
    for r in rows:
        lines.append(f"{r.case:<50} {r.ms:>8.2f}  {r.ratio:>5.2f}x  {r.baseline}")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=20, help="timed rounds (median reported)")
    parser.add_argument("--json", help="also write the rows to this JSON file")


def run(args: argparse.Namespace) -> int:
    if args.repeats < 1:
        raise ValueError(f"--repeats: expected at least 1, got {args.repeats}")
    rows, facts = embed_benchmark(args.repeats)
    print("Embedding costs, Panoptic setting: 5 views x 128 x 240 x 15 heatmaps (8.8 MiB float32), 80x80x20 voxels;")
    print(f"median of {args.repeats} interleaved rounds, {get_num_threads()} core threads. Machine: {machine_summary()}")
    print(format_rows(rows))
    print(f"a pickled builder: {facts['pickle_kib']:.1f} KiB (rig, space, geometry; the {facts['table_mib']:.1f} MiB "
          "sampling table is rebuilt on unpickling)")
    write_json({"machine": machine_summary(), "rows": [asdict(r) | {"ratio": r.ratio} for r in rows]} | facts,
               args.json)
    return 0
