"""Chooses a shipped model's default ``min_score`` on VALIDATION scenes (seed 1000003, never the
test seed 2000003 of docs/MODEL_ZOO.md): the lowest threshold of a grid, from 0.05 (above the
networks' scores on an empty frame), whose verified and refined output (``refine="full"``, the
default everywhere) has precision@500 >= 95 % on every rig given.
One network run per scene (every slot kept), then each threshold filters and refines.

    python scripts/choose_min_score.py --model universal --rigs shelf campus panoptic pose2sim --scenes 100
    python scripts/choose_min_score.py --model shelf --rigs shelf --scenes 100 --write   # store it in the model

``--write`` stores the choice in the shipped model's metadata (``config.min_score``, and the record
``extra.min_score_choice``), read by ``zoo.load_model`` (weights unchanged).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np
import torch

from fastervoxelpose.evaluation.heldout import pose_matches
from fastervoxelpose.training.data import heldout_scenes
from fastervoxelpose.refine import HeatmapEvidence, Refiner
from fastervoxelpose.training.config import config_from_dict, load_config
from fastervoxelpose.runtime.zoo import load_model, model_info, set_min_score

RIG_CONFIGS = {"shelf": "configs/shelf.yaml", "campus": "configs/campus.yaml", "panoptic": "configs/panoptic.yaml",
               "pose2sim": "configs/eval/pose2sim.yaml"}
GRID = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
#: The lowest threshold chosen: the shipped models score an empty frame (all-zero heatmaps) at up
#: to 0.006, so a default of 0 would pass that noise to users of the raw network output
#: (``model(...).valid``), which is not refined.
MIN_CHOICE = 0.05
VALIDATION_SEED = 1_000_003


def rig_curve(name: str, rig_name: str, scenes: int) -> dict[float, dict[str, float]]:
    """Precision@500 / recall@500 of the refined output per threshold of :data:`GRID`."""
    model = load_model(name)
    own = config_from_dict(model_info(name)["extra"]["training_config"], name)
    # a model trained on random rigs is pointed at each rig; a rig model is measured on its own
    adapt = own.data.random_rigs is not None
    tcfg = load_config(RIG_CONFIGS[rig_name])
    if not adapt and tcfg.data.rig != own.data.rig:
        raise ValueError(f"--rigs: {name} was trained for {own.data.rig}, not for the {rig_name} rig "
                         f"({tcfg.data.rig}); only a model trained on random rigs is measured on other rigs")
    if not adapt:
        tcfg = own
    rig, ds = heldout_scenes(model, tcfg, scenes, VALIDATION_SEED, adapt=adapt)
    model.config = dataclasses.replace(model.config, min_score=-1e9)  # every slot: thresholds below
    refiner = Refiner(rig, model.config.skeleton, root_joints=model.config.root_joints)
    counts = {t: [0, 0, 0] for t in GRID}  # matches, predictions, ground truth
    for i in range(len(ds)):
        s = ds[i]
        with torch.no_grad():
            out = model(torch.from_numpy(s["heatmaps"][None]), rig)
        valid = out.valid[0].numpy()
        poses, scores = out.poses[0].numpy()[valid].astype(np.float64), out.scores[0].numpy()[valid]
        roots = out.roots[0].numpy()[valid].astype(np.float64)
        gt = np.asarray(s["poses"], np.float64)[:int(s["num_people"])]
        evidence = HeatmapEvidence(s["heatmaps"], model.config.heatmap_geometry, 0.5)
        for t in GRID:
            keep = scores > t
            r = refiner(poses[keep], scores[keep], evidence, "full", roots=roots[keep])
            c = counts[t]
            c[0] += pose_matches(r.poses, r.scores, gt)
            c[1] += len(r)
            c[2] += len(gt)
    return {t: {"precision@500": m / max(p, 1), "recall@500": m / max(g, 1), "predictions": p}
            for t, (m, p, g) in counts.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="a shipped model name")
    parser.add_argument("--rigs", nargs="+", required=True, choices=sorted(RIG_CONFIGS))
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--target", type=float, default=0.95, help="precision@500 to reach on every rig")
    parser.add_argument("--write", action="store_true", help="store the choice in the shipped model")
    parser.add_argument("--json", help="write the curves to this file")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    curves = {rig: rig_curve(args.model, rig, args.scenes) for rig in args.rigs}
    print(f"{args.model}: validation scenes (seed {VALIDATION_SEED}, {args.scenes} per rig), refine=full")
    print("min_score  " + "  ".join(f"{rig:>22}" for rig in args.rigs) + "   (precision / recall @500, %)")
    for t in GRID:
        print(f"{t:9.2f}  " + "  ".join(f"{100 * c[t]['precision@500']:10.1f} / {100 * c[t]['recall@500']:5.1f}"
                                        for c in curves.values()))
    ok = [t for t in GRID if t >= MIN_CHOICE and all(c[t]["precision@500"] >= args.target for c in curves.values())]
    if not ok:
        print(f"no threshold of the grid reaches precision {args.target:.0%} on every rig")
        return 1
    choice = ok[0]
    print(f"chosen min_score {choice} (the lowest >= {MIN_CHOICE} with precision >= {args.target:.0%} on "
          f"{', '.join(args.rigs)})")
    record = {"min_score": choice, "lowest_choice": MIN_CHOICE, "target_precision@500": args.target,
              "seed": VALIDATION_SEED, "scenes": args.scenes, "refine": "full",
              "curves": {rig: {str(t): v for t, v in c.items()} for rig, c in curves.items()}}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(record, f, indent=1)
    if args.write:
        print(f"wrote {set_min_score(args.model, choice, record)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
