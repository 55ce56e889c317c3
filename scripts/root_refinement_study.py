"""Where in its bird's-eye cell a proposal's root goes, A/B (docs/MODEL_ZOO.md, "Roots at the
peak of the bird's-eye map").

Evaluates a shipped model on held-out synthetic scenes once per ``ModelConfig.root_refinement``
(``offset``: the offset head, the behaviour before; ``peak``: the parabola through the root
heatmap's peak, the default; ``none``: the cell centre), on the same scenes, the network alone
and refined, and prints one JSON line per refinement with the protocol's metrics
(:func:`fastervoxelpose.evaluation.heldout.evaluate_stages`). Choose on the validation seed
(1000003); report on the test seed (2000003, ``eval``'s default).

    python scripts/root_refinement_study.py --model universal --config configs/shelf.yaml --scenes 200
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import torch

from fastervoxelpose.core.array_ops import ROOT_REFINEMENTS
from fastervoxelpose.evaluation.heldout import batches, evaluate_stages
from fastervoxelpose.runtime.loading import load_model
from fastervoxelpose.training.config import load_config
from fastervoxelpose.training.data import heldout_scenes

KEYS = ("pcp3d", "ap@25", "ap@50", "ap@150", "mpjpe@500", "recall@500", "precision@500", "hdn_root_error")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="universal", help="a shipped model name or a checkpoint")
    parser.add_argument("--config", required=True, help="the training config whose data define the scenes")
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=2_000_003, help="2000003: test; 1000003: validation")
    parser.add_argument("--clean", action="store_true", help="heatmaps without detector noise")
    parser.add_argument("--refinements", nargs="+", default=["offset", "peak"], choices=ROOT_REFINEMENTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, _ = load_model(args.model)
    tcfg = load_config(args.config)
    rig, scenes = heldout_scenes(model, tcfg, args.scenes, args.seed, clean=args.clean, adapt=True)
    adapted = model.config
    head = "campus" if tcfg.model.preset == "campus" else "shelf"
    for refinement in args.refinements:
        model.config = dataclasses.replace(adapted, root_refinement=refinement)
        stages = evaluate_stages(model, rig, batches(scenes, 4), ("none", "full"), pcp_head=head)
        print(json.dumps({"model": args.model, "config": args.config, "clean": args.clean, "seed": args.seed,
                          "root_refinement": refinement,
                          **{stage: {k: round(float(v), 4) for k, v in metrics.items() if k in KEYS}
                             for stage, metrics in stages.items()}}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
