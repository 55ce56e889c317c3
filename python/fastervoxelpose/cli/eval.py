"""``fastervoxelpose eval``: models on held-out synthetic scenes, Panoptic or Shelf/Campus; a table and JSON."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch

from ..evaluation.heldout import (TABLE_KEYS, batches, evaluate_shelf_campus, evaluate_stages, finite_or_none,
                                  format_table)
from ..models import FasterVoxelPose
from ..refine import REFINE_MODES
from ..training.data import heldout_scenes


# --- command line ---------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, action="append",
                        help="a shipped model name (shelf, campus, panoptic) or a .safetensors checkpoint; repeatable")
    parser.add_argument("--data", default="synthetic", choices=["synthetic", "panoptic", "shelf", "campus"],
                        help="synthetic: held-out scenes; panoptic: a sequence folder; shelf/campus: actorsGT + detections")
    parser.add_argument("--config", help="training config whose data section defines the synthetic scenes "
                                         "(default: the model's shipped config)")
    parser.add_argument("--scenes", type=int, default=200, help="held-out synthetic scenes")
    parser.add_argument("--seed", type=int, default=2_000_003,
                        help="seed of the held-out scenes (training validation uses 1000003)")
    parser.add_argument("--clean", action="store_true", help="synthetic heatmaps without detector noise")
    parser.add_argument("--evidence", choices=("heatmaps", "keypoints"), default="heatmaps",
                        help="what the refinement reads of each synthetic scene: its heatmaps (default), or the 2D "
                             "people they were drawn from, with the same errors, as infer --keypoints reads a 2D "
                             "detector's (sub-pixel; the heatmaps centre each joint on an integer pixel)")
    parser.add_argument("--root", help="Panoptic sequence folder, or the Shelf/Campus folder")
    parser.add_argument("--actors-gt", help="Shelf/Campus actorsGT.mat")
    parser.add_argument("--calibration", help="Shelf/Campus calibration JSON")
    parser.add_argument("--predictions", help="Shelf/Campus 2D detection pickle")
    parser.add_argument("--min-score", type=float, help="override the model's detection threshold (min_score)")
    parser.add_argument("--adapt", action="store_true",
                        help="synthetic data: point each model at the config's capture space (regridded to the model's "
                             "voxel spacing) and heatmap geometry, e.g. the 'universal' model on any rig")
    parser.add_argument("--refine", default="full", choices=REFINE_MODES + ("all",),
                        help="synthetic/panoptic: the network's poses verified and refined with the heatmaps (full, "
                             "the default), verified only (verify), alone (none), or all three from one network run "
                             "(all: one row per stage)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    parser.add_argument("--json", dest="json_out",
                        help="write the metrics to this JSON file (inf/nan, e.g. MPJPE with no match, as null)")


def _load(name: str) -> tuple[FasterVoxelPose, dict[str, Any]]:
    from ..io.checkpoints import load_checkpoint, read_checkpoint_metadata
    from ..runtime.zoo import available_models, load_model

    if name in available_models():
        model = load_model(name)
        return model, read_checkpoint_metadata(getattr(model, "zoo_path"))
    path = Path(name)
    if not path.exists():
        raise FileNotFoundError(f"--model: {name} is neither a shipped model ({available_models()}) nor a file")
    return load_checkpoint(path), read_checkpoint_metadata(path)


def run(args: argparse.Namespace) -> int:
    from ..training.config import config_from_dict, load_config

    if args.scenes < 1:
        raise ValueError(f"--scenes: expected a number of held-out scenes >= 1, got {args.scenes}")
    if args.batch_size < 1:
        raise ValueError(f"--batch-size: expected a whole number >= 1, got {args.batch_size}")
    if args.threads is not None and args.threads < 0:
        raise ValueError(f"--threads: expected a whole number >= 0 (0: torch's default), got {args.threads}")
    if args.threads:
        torch.set_num_threads(args.threads)
    results: dict[str, dict[str, Any]] = {}
    stages = REFINE_MODES if getattr(args, "refine", "full") == "all" else (getattr(args, "refine", "full"),)
    staged: dict[str, dict[str, Any]]
    for name in args.model:
        model, meta = _load(name)
        if args.min_score is not None:
            import dataclasses
            model.config = dataclasses.replace(model.config, min_score=args.min_score)
        t0 = time.perf_counter()
        if args.data == "synthetic":
            if args.config:
                tcfg = load_config(args.config)
            elif "training_config" in meta.get("extra", {}):
                tcfg = config_from_dict(meta["extra"]["training_config"], f"{name} (embedded config)")
            else:
                raise ValueError(f"--config: {name} carries no training config; pass --config")
            rig, ds = heldout_scenes(model, tcfg, args.scenes, args.seed, clean=args.clean,
                                     adapt=getattr(args, "adapt", False),
                                     keypoints=getattr(args, "evidence", "heatmaps") == "keypoints")
            head = "campus" if tcfg.model.preset == "campus" else "shelf"
            staged = evaluate_stages(model, rig, batches(ds, args.batch_size), stages, pcp_head=head)
        elif args.data == "panoptic":
            from ..datasets import PanopticSequence
            if not args.root:
                raise ValueError("--root: the Panoptic sequence folder is needed for --data panoptic")
            seq = PanopticSequence(args.root, joints=model.config.num_joints)
            geo = [model.config.heatmap_geometry] * len(seq.rig)
            samples = ({"heatmaps": seq.heatmaps(f, geo), "poses": f.poses_mm, "visibility": f.visibility,
                        "num_people": len(f.poses_mm)} for f in seq)
            staged = evaluate_stages(model, seq.rig, batches(samples, args.batch_size), stages, pcp_head=None)
        else:
            from ..datasets import ShelfCampus
            if not (args.actors_gt and args.calibration and args.predictions):
                raise ValueError("--actors-gt, --calibration and --predictions are needed for --data shelf/campus")
            real = ShelfCampus(args.actors_gt, args.calibration, args.data, args.predictions)
            if real.geometries()[0].heatmap_size != model.config.heatmap_geometry.heatmap_size:
                raise ValueError(f"--model: {name} expects heatmaps {model.config.heatmap_geometry.heatmap_size}, "
                                 f"{args.data} gives {real.geometries()[0].heatmap_size}")
            pcp = evaluate_shelf_campus(model, real, batch_size=args.batch_size)
            groups = {f"pcp_{k}": v for k, v in pcp["groups"].items()}  # type: ignore[union-attr]
            staged = {"none": {"pcp3d": pcp["average"], **groups,
                               "recall@500": pcp["recall@500"], "pcp_per_actor": pcp["pcp_per_actor"],
                               "frames": float(len(real))}}
        for stage, metrics in staged.items():
            results[name if len(staged) == 1 else f"{name} [{stage}]"] = {
                **metrics, "eval_seconds": time.perf_counter() - t0, "refine": stage}
    print(format_table(results, [k for k in TABLE_KEYS if any(k in m for m in results.values())]))
    if args.json_out:
        doc = {"data": args.data, "scenes": args.scenes, "seed": args.seed, "clean": bool(args.clean),
               "evidence": getattr(args, "evidence", "heatmaps"),
               "refine": getattr(args, "refine", "full"), "results": results}
        Path(args.json_out).write_text(json.dumps(finite_or_none(doc), indent=1, allow_nan=False))
    return 0
