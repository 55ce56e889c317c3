"""``fastervoxelpose train --config FILE [--resume] [--set key=value ...]``."""

from __future__ import annotations

import argparse
import logging

import yaml  # type: ignore[import-untyped]

from ..training.config import load_config
from ..training.loop import Trainer, refuse_existing_run

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="training config (YAML), e.g. configs/shelf.yaml")
    parser.add_argument("--resume", action="store_true",
                        help="continue from the newest checkpoint in the run's output_dir (exactly where it stopped)")
    parser.add_argument("--output", help="override run.output_dir")
    parser.add_argument("--steps", type=int, help="override run.steps")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override any config key, e.g. --set run.batch_size=4 --set optim.lr=1e-3")


def parse_overrides(items: list[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(value)
    return out


def run(args: argparse.Namespace) -> int:
    overrides = parse_overrides(args.overrides)
    if args.output:
        overrides["run.output_dir"] = args.output
    if args.steps is not None:
        overrides["run.steps"] = args.steps
    cfg = load_config(args.config, overrides)
    if args.output:  # relative to the working directory, not the config file
        from pathlib import Path
        cfg.run.output_dir = str(Path(args.output).resolve())
    if not args.resume:
        refuse_existing_run(cfg.run.output_dir)  # before building the data sets
    try:
        result = Trainer(cfg).train(resume=args.resume)
    finally:
        import torch.distributed as tdist
        if tdist.is_available() and tdist.is_initialized():  # a torchrun process: leave the group cleanly
            tdist.destroy_process_group()
    last = ", ".join(f"{k} {v:.4g}" for k, v in result.last_losses.items())
    log.info("done: %d steps, %.0f s; last losses: %s", result.steps, result.elapsed_s, last)
    print(f"final weights: {result.final_path}")
    return 0
