"""``fastervoxelpose bench threads``: torch/OpenMP thread settings for the end-to-end frame, each
in a fresh child process (OpenMP reads ``OMP_WAIT_POLICY`` and ``GOMP_SPINCOUNT`` when it starts),
without and with one competing busy process (a pure-Python spin loop started and stopped by this
command).

Why: with the OpenMP default (idle threads spin-wait 300,000 iterations for work after each
parallel region) a 2-thread torch forward on a 2-core machine collapses when another process holds
a core: the spinning thread and the one doing the work take turns on the remaining core.
``OMP_WAIT_POLICY=PASSIVE`` makes idle threads sleep at once, which costs a wake-up per small
convolution on an idle machine; a short spin (``GOMP_SPINCOUNT=3000``, the command line's default,
``threading_defaults.py``) keeps the idle-machine speed and most of PASSIVE's robustness.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any, Sequence

from ..core.threading_defaults import SHORT_SPIN_COUNT
from .common import hardware, load_average, write_json

__all__ = ["Setting", "SETTINGS", "threads_benchmark"]


@dataclass(frozen=True)
class Setting:
    torch_threads: int
    wait_policy: str  # "default" (libgomp's long spin), "PASSIVE" (no spin) or "short spin"
    in_flight: int = 1  # frames in progress at once (2: geometry of one overlaps the CNNs of another)

    @property
    def label(self) -> str:
        overlap = ", 2 frames in flight" if self.in_flight > 1 else ""
        policy = f"short spin (GOMP_SPINCOUNT={SHORT_SPIN_COUNT})" if self.wait_policy == "short spin" else \
            self.wait_policy
        return f"torch {self.torch_threads} thread{'s' if self.torch_threads > 1 else ''}, OMP {policy}{overlap}"

    def child_env(self, env: dict[str, str]) -> dict[str, str]:
        """``env`` with this setting's OpenMP spin variables (and no others)."""
        env = {k: v for k, v in env.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
        if self.wait_policy == "PASSIVE":
            env["OMP_WAIT_POLICY"] = "PASSIVE"
        elif self.wait_policy == "short spin":
            env["GOMP_SPINCOUNT"] = SHORT_SPIN_COUNT
        elif self.wait_policy != "default":
            raise ValueError(f"wait_policy: expected 'default', 'PASSIVE' or 'short spin', got {self.wait_policy!r}")
        return env


SETTINGS = (Setting(2, "default"), Setting(2, "PASSIVE"), Setting(2, "short spin"), Setting(1, "default"),
            Setting(1, "PASSIVE"), Setting(1, "PASSIVE", 2), Setting(2, "PASSIVE", 2), Setting(2, "short spin", 2))


def _child(setting: Setting, frames: int, people: int) -> dict[str, Any]:
    import torch

    from .common import panoptic_rig, scene_heatmaps, scene_poses
    from .end_to_end import FrameRunner, panoptic_model, run_pipelined

    torch.set_num_threads(setting.torch_threads)
    torch.set_flush_denormal(True)
    model, _ = panoptic_model(64)
    rig = panoptic_rig()
    runner = FrameRunner(model, rig, geometry="rust", bf16=True, people=people)
    x = runner.prepare(scene_heatmaps(rig, model.config.heatmap_geometry, scene_poses(people)))
    for _ in range(3):
        runner.run(x)
    if setting.in_flight == 1:
        times = []
        for _ in range(frames):
            start = time.perf_counter()
            runner.run(x)
            times.append(1e3 * (time.perf_counter() - start))
        return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times)}
    # throughput with frames overlapping: wall time per frame over chunks of 4 frames
    per_frame = [run_pipelined(runner, [x] * 4, setting.in_flight)[0] for _ in range(max(1, frames // 4))]
    return {"median_ms": statistics.median(per_frame), "min_ms": min(per_frame), "max_ms": max(per_frame)}


def _spawn(setting: Setting, frames: int, people: int) -> dict[str, Any]:
    env = setting.child_env(dict(os.environ))
    spec = f"{setting.torch_threads},{setting.wait_policy},{setting.in_flight}"
    cmd = [sys.executable, "-m", "fastervoxelpose.bench", "threads", "--child", spec, "--frames", str(frames),
           "--people", str(people)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"threads child {spec} failed ({done.returncode}): {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def threads_benchmark(frames: int = 20, people: int = 4, settings: Sequence[Setting] = SETTINGS,
                      competitor: bool = True) -> dict[str, Any]:
    load_before = load_average()
    rows = []
    for busy in ((False, True) if competitor else (False,)):
        spinner = None
        if busy:
            spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            time.sleep(0.5)
        try:
            for s in settings:
                result = _spawn(s, frames, people)
                rows.append({"setting": s.label, "torch_threads": s.torch_threads, "wait_policy": s.wait_policy,
                             "in_flight": s.in_flight, "competing_process": busy, **result,
                             "load_average": load_average()[0]})
        finally:
            if spinner is not None:
                spinner.kill()
                spinner.wait()
    return {"suite": "threads", "hardware": hardware(), "frames": frames, "people": people,
            "load_average_before": list(load_before), "load_average_after": list(load_average()), "rows": rows}


def format_threads(report: dict[str, Any]) -> str:
    lines = ["| setting | competing busy process | median ms/frame | min | max | load avg |",
             "|---|---|---:|---:|---:|---:|"]
    for r in report["rows"]:
        lines.append(f"| {r['setting']} | {'yes' if r['competing_process'] else 'no'} | {r['median_ms']:.1f} | "
                     f"{r['min_ms']:.1f} | {r['max_ms']:.1f} | {r['load_average']:.1f} |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=20, help="timed frames per setting")
    parser.add_argument("--people", type=int, default=4)
    parser.add_argument("--no-competitor", action="store_true", help="skip the runs beside a busy process")
    parser.add_argument("--child", help=argparse.SUPPRESS)  # THREADS,POLICY,IN_FLIGHT: one setting, JSON on stdout
    parser.add_argument("--json", help="also write the report to this JSON file")


def run(args: argparse.Namespace) -> int:
    if args.frames < 1:
        raise ValueError(f"--frames: expected at least 1, got {args.frames}")
    if args.child:
        threads, policy, in_flight = args.child.split(",")
        print(json.dumps(_child(Setting(int(threads), policy, int(in_flight)), args.frames, args.people)))
        return 0
    report = threads_benchmark(args.frames, args.people, competitor=not args.no_competitor)
    print(f"Thread settings, Rust geometry + bf16 CNNs, {args.people} people, {args.frames} frames per setting, "
          f"load average {report['load_average_before'][0]:.2f} -> {report['load_average_after'][0]:.2f}")
    print(format_threads(report))
    write_json(report, args.json)
    return 0
