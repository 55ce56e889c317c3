"""``fastervoxelpose ship RUN_DIR NAME``: the final weights of a training run as a shipped model."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..io.checkpoints import read_checkpoint_metadata, training_init
from ..runtime.zoo import MODELS, WEIGHTS_DIR, _learning_curve, export_model, lineage


def _own_result(results: dict[str, Any], final: Path, where: str) -> dict[str, Any]:
    """The entry of ``results`` (an eval JSON's, keyed by ``--model``) for the weights ``final``:
    the only one, or the one whose path is ``final``."""
    if len(results) == 1:
        return next(iter(results.values()))
    for key, value in results.items():
        if Path(key).resolve() == final.resolve():
            return value
    raise SystemExit(f"--metrics: {where} holds {len(results)} models ({sorted(results)}), none of them {final}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir")
    parser.add_argument("name", choices=sorted(MODELS))
    parser.add_argument("--metrics", help="JSON written by 'fastervoxelpose eval --json'")
    parser.add_argument("--hardware", default="", help="where it was trained, e.g. '1 core of a Xeon (AMX)'")
    parser.add_argument("--command", dest="training_command", default="", help="the training command, recorded verbatim")
    parser.add_argument("--rig-metrics", action="append", default=[], metavar="RIG=JSON",
                        help="'fastervoxelpose eval --json' results on another rig, stored under extra.rig_results.RIG "
                             "(repeatable; for the 'universal' model)")
    parser.add_argument("--out-dir", default=str(WEIGHTS_DIR))


def run(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir)
    final = run_dir / "final.safetensors"
    if not final.exists():
        raise SystemExit(f"run_dir: {final} does not exist")
    trained = read_checkpoint_metadata(final)["extra"]
    extra: dict[str, Any] = {"hardware": args.hardware, "command": args.training_command,
                             "training_seconds": trained.get("elapsed_s"), "steps": trained.get("step")}
    if trained.get("soup_of"):  # `fastervoxelpose average`: the members' records and curves
        extra["soup_of"] = trained["soup_of"]
        extra["learning_curve"] = {"members": [_learning_curve(Path(m["from"]).parent) for m in trained["soup_of"]]}
    else:
        extra["learning_curve"] = _learning_curve(run_dir)
    # the record taken when training read its start (newer runs), else read now, before writing:
    # the run may have continued the very model it replaces
    start = trained.get("init") or lineage(training_init(trained))
    if start:
        extra["init"] = start
    if args.metrics:
        doc = json.loads(Path(args.metrics).read_text())
        extra["metrics"] = {"data": doc.get("data"), "scenes": doc.get("scenes"), "seed": doc.get("seed"),
                            "clean": doc.get("clean"), **_own_result(doc["results"], final, args.metrics)}
    for item in args.rig_metrics:
        rig, sep, file = item.partition("=")
        if not sep:
            raise SystemExit(f"--rig-metrics: expected RIG=JSON, got {item!r}")
        doc = json.loads(Path(file).read_text())
        extra.setdefault("rig_results", {})[rig] = {"scenes": doc.get("scenes"), "seed": doc.get("seed"),
                                                    "results": doc["results"]}
    path = export_model(final, args.name, extra, args.out_dir)
    print(f"{path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0
