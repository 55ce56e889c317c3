"""The ``fastervoxelpose`` command line.

Every program of the package starts here (``fastervoxelpose COMMAND``): each sub-command lives in
its own module of this package that provides ``add_arguments(parser)`` and
``run(args) -> int``; :data:`COMMANDS` lists them. Add a command by adding one line there."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from typing import Sequence

from ..core.threading_defaults import set_default_spin

#: command name -> (module providing add_arguments/run, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("fastervoxelpose.cli.demo", "run the shipped models end to end on real rigs shipped with the package"),
    "bench": ("fastervoxelpose.bench", "benchmarks with ratios against a baseline measured in the same run"),
    "train": ("fastervoxelpose.cli.train", "train a model from a YAML config (synthetic scenes or Panoptic)"),
    "campaign": ("fastervoxelpose.cli.campaign",
                 "the long run: train the default models in resumable stages until their curves flatten"),
    "average": ("fastervoxelpose.cli.average",
                "average the final weights of runs that continued the same weights (a model soup)"),
    "eval": ("fastervoxelpose.cli.eval", "evaluate models on held-out synthetic, Panoptic or Shelf/Campus data"),
    "ship": ("fastervoxelpose.cli.ship", "ship the final weights of a training run as a packaged model (weights/NAME)"),
    "calib": ("fastervoxelpose.cli.calib", "check a camera rig (coverage, convention warnings) or convert its format"),
    "export": ("fastervoxelpose.cli.export", "export a checkpoint as fp16 safetensors and/or its CNNs as TorchScript"),
    "infer": ("fastervoxelpose.cli.infer", "3D poses from a rig and 2D keypoints/heatmaps per frame, streamed to JSONL"),
    "track-eval": ("fastervoxelpose.cli.track_eval", "id switches and MOTA of the tracker on synthetic mocap crossings"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser with every command listed; only ``command``'s own arguments are added (None:
    every command's), so that a run imports one command module, not all of them and torch with
    them (``fastervoxelpose --help`` took 6 s)."""
    parser = argparse.ArgumentParser(prog="fastervoxelpose",
                                     description="Real-time multi-view multi-person 3D human pose estimation.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        parsed = sub.add_parser(name, help=help_text, description=help_text)
        if command is None or name == command:
            importlib.import_module(module).add_arguments(parsed)
    return parser


def _command_of(argv: Sequence[str]) -> str:
    """The command word of ``argv`` (its first argument that is not an option), or '' if none."""
    return next((a for a in argv if not a.startswith("-")), "")


def main(argv: Sequence[str] | None = None) -> int:
    set_default_spin()  # before the sub-commands import torch
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(_command_of(argv)).parse_args(argv)
    args.argv = argv  # which options were written, whatever their value (--config must not override them)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(module.run(args))
    except (ValueError, OSError) as exc:  # OSError: FileNotFoundError, a full disk, permissions
        print(f"fastervoxelpose {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fastervoxelpose {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
