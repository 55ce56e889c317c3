"""``fastervoxelpose bench train``: training samples per second per core, today's step against
the cheaper ones, each a short real training run (``fastervoxelpose train``, the same seed, so
the same scenes) in a fresh child process, the settings interleaved round by round so that a
noisy, shared machine slows them alike. Reports each setting's samples per second of the
training clock per core and samples per CPU second of the training process (the measure that
a machine shared with other jobs does not distort), each with its ratio to the baseline of the
same round.

Settings (each a set of training-config overrides, plus environment variables for the child):

* ``baseline``: the training step before this work (``run.keep_freed_memory: false``, every person);
* ``malloc (env)``: glibc told by environment variables to keep freed memory (``MALLOC_MMAP_THRESHOLD_``,
  ``MALLOC_TRIM_THRESHOLD_``, ``MALLOC_TOP_PAD_``) instead of unmapping every large tensor and
  page-faulting it back in; ``keep_freed_memory``: the same set by the trainer itself (the default now);
* ``joint_people=N``: the joint network trains on at most N people per scene (``optim.joint_people``);
* ``workers=1``: the scenes are generated in a loader process, overlapped with the step (one more core);
* ``threads=2``: torch on two threads (two cores);
* ``2 processes``: data-parallel under ``torchrun`` (gloo), one scene per process (two cores).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .common import hardware, load_average, write_json

__all__ = ["TrainSetting", "SETTINGS", "MALLOC_ENV", "samples_per_second"]

#: glibc malloc settings that keep freed memory mapped: the default unmaps every block above
#: 128 KiB-32 MiB on free, and the next step's tensors of the same size page-fault back in.
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(32 << 20), "MALLOC_TRIM_THRESHOLD_": str(4 << 30),
              "MALLOC_TOP_PAD_": str(256 << 20)}


@dataclass(frozen=True)
class TrainSetting:
    label: str
    overrides: dict[str, Any] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    cores: int = 1
    processes: int = 1  # > 1: data-parallel under torchrun (gloo), one thread each


_TODAY = {"run.keep_freed_memory": False}
SETTINGS = (
    TrainSetting("baseline (before this work)", _TODAY),
    TrainSetting("malloc (env)", _TODAY, MALLOC_ENV),
    TrainSetting("keep_freed_memory"),
    TrainSetting("joint_people=2", {**_TODAY, "optim.joint_people": 2}),
    TrainSetting("joint_people=2 + keep_freed_memory", {"optim.joint_people": 2}),
    TrainSetting("joint_people=1 + keep_freed_memory", {"optim.joint_people": 1}),
    TrainSetting("joint_people=2 + keep_freed_memory + workers=1", {"optim.joint_people": 2, "data.workers": 1},
                 cores=2),
    TrainSetting("joint_people=2 + keep_freed_memory + threads=2", {"optim.joint_people": 2, "run.threads": 2},
                 cores=2),
    TrainSetting("joint_people=2 + keep_freed_memory + 2 processes", {"optim.joint_people": 2}, cores=2,
                 processes=2),
)


def samples_per_second(train_csv: Path, batch_size: int, skip: int = 1) -> tuple[float, float, int]:
    """Samples per second of a run's ``train.csv`` (logged every step), leaving out the first
    ``skip`` steps (warm-up): per second of the training clock (``elapsed_s``) and per CPU second
    of the training process (``cpu_s``: on a shared machine the measure of a core's work; NaN
    for logs without it); and the steps timed."""
    with open(train_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if len(rows) <= skip:
        raise ValueError(f"{train_csv}: {len(rows)} rows, need more than {skip}")
    first, last = rows[skip - 1], rows[-1]
    steps = int(last["step"]) - int(first["step"])
    wall = steps * batch_size / (float(last["elapsed_s"]) - float(first["elapsed_s"]))
    cpu = steps * batch_size / (float(last["cpu_s"]) - float(first["cpu_s"])) if last.get("cpu_s") else float("nan")
    return wall, cpu, steps


def _child(config: str, steps: int, setting: TrainSetting, base: dict[str, Any], folder: Path) -> dict[str, Any]:
    overrides = {**base, **setting.overrides, "run.steps": steps, "run.val_every": 0, "run.log_every": 1,
                 "run.checkpoint_every": steps, "run.time_limit_s": 0, "run.progress": "off"}
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={setting.processes}"] \
        if setting.processes > 1 else [sys.executable]
    args = [*launcher, "-m", "fastervoxelpose", "train", "--config", config, "--output", str(folder)]
    for key, value in overrides.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    env = {k: v for k, v in os.environ.items() if k not in MALLOC_ENV} | setting.env
    subprocess.run(args, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall, cpu, timed = samples_per_second(folder / "train.csv", int(base.get("run.batch_size", 2)))
    return {"samples_per_s": wall, "samples_per_cpu_s": cpu, "steps_timed": timed}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="configs/universal.yaml", help="the training config to time")
    parser.add_argument("--steps", type=int, default=8, help="steps per run (the first is not timed)")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of all settings, interleaved")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="training-config overrides for every setting (e.g. model.init=universal)")
    parser.add_argument("--only", action="append", default=[], metavar="LABEL", help="time only these settings")
    parser.add_argument("--json", help="write the results here")


def run(args: argparse.Namespace) -> int:
    from ..cli.train import parse_overrides

    base = parse_overrides(args.overrides)
    settings = [s for s in SETTINGS if not args.only or s.label in args.only]
    if not settings:
        raise ValueError(f"--only: no setting is called {args.only} (known: {[s.label for s in SETTINGS]})")
    if args.steps < 3:
        raise ValueError(f"--steps: expected at least 3 (the first step is not timed), got {args.steps}")
    # per setting: samples per second of the training clock per core, and per CPU second
    measures: dict[str, dict[str, list[float]]] = {s.label: {"wall": [], "cpu": [], "wall_x": [], "cpu_x": []}
                                                   for s in settings}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            base_wall = base_cpu = None
            for i, s in enumerate(settings):
                result = _child(args.config, args.steps, s, base, Path(tmp) / f"r{r}_{i}")
                wall, cpu = result["samples_per_s"] / s.cores, result["samples_per_cpu_s"]
                base_wall, base_cpu = base_wall or wall, base_cpu or cpu
                m = measures[s.label]
                m["wall"].append(wall); m["cpu"].append(cpu)
                m["wall_x"].append(wall / base_wall); m["cpu_x"].append(cpu / base_cpu)
                print(f"round {r + 1}: {s.label}: {wall:.3f} samples/s/core ({wall / base_wall:.2f}x), "
                      f"{cpu:.3f} samples per CPU s ({cpu / base_cpu:.2f}x)", flush=True)
    print(f"\n{args.config}, {args.steps - 1} timed steps per run, {args.rounds} rounds, {hardware()['cpu']}, "
          f"load average {load_average()[0]:.1f}")
    print(f"| setting | cores | samples/s/core | x {settings[0].label} | samples per CPU s | x {settings[0].label} |")
    print("|---|---|---|---|---|---|")
    med = statistics.median
    for s in settings:
        m = measures[s.label]
        print(f"| {s.label} | {s.cores} | {med(m['wall']):.3f} | {med(m['wall_x']):.2f} | {med(m['cpu']):.3f} | "
              f"{med(m['cpu_x']):.2f} |")
    print("(medians over the rounds; a ratio is the median of the rounds' ratios; CPU seconds are the training "
          "process's, all its threads, loader workers not included)")
    if args.json:
        write_json({"config": args.config, "steps": args.steps, "rounds": args.rounds, "hardware": hardware(),
                    "load_average": load_average(), "measures": measures}, args.json)
    return 0
