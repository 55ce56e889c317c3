"""``fastervoxelpose average``: the mean of the final weights of runs that continued the same weights."""

from __future__ import annotations

import argparse

from ..training.average import average_runs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", help="training run folders (each with final.safetensors), same network "
                                                "and same model.init")
    parser.add_argument("--output", required=True, help="folder for final.safetensors")


def run(args: argparse.Namespace) -> int:
    print(average_runs(args.runs, args.output))
    return 0
