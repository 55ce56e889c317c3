"""How many of the true people any multi-view method can find on the synthetic protocol
(docs/MODEL_ZOO.md, "The recall the heatmaps allow").

For each true person of the held-out scenes it counts the views that *support* it in the sense of
the verification (``RefineConfig.min_joints`` joints with a heatmap peak of at least ``min_peak``
in the search window around the true projection), and prints, per number of supporting views,
the share of the people. Two upper bounds of Recall@500 follow:

* ``evidence in >= 2 views``: a person whom fewer than two views show has no second ray for its
  depth, so no triangulation places it (the detector's bird's-eye map is such an intersection);
  it is also given with a single joint's peak counting as a view (the loosest reading);
* ``verification from the true poses``: the shipped ``Refiner`` given the true poses as its
  candidates, all of a scene at once (so that people whose peaks coincide in a view compete, as
  they do behind the network), keeps this share within 500 mm (MPJPE) of its true person.

It runs no network: these are properties of the scenes and heatmaps, not of a model (the model
only sets the heatmap geometry and, with ``--adapt``, the capture space, as in ``eval``).

    python scripts/recall_floor_study.py --config configs/shelf.yaml --scenes 200 [--clean]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from fastervoxelpose.refine import HeatmapEvidence, Refiner
from fastervoxelpose.refine.association import heatmap_observations, pose_pixels
from fastervoxelpose.runtime.loading import load_model
from fastervoxelpose.training.config import load_config
from fastervoxelpose.training.data import heldout_scenes


def peaks_per_view(refiner: Refiner, truth: np.ndarray, evidence: HeatmapEvidence) -> np.ndarray:
    """``(P, V)`` how many of each true person's joints, the person alone, have a peak in their
    windows."""
    cfg = refiner.config
    proj, front, depth = pose_pixels(refiner.cams, truth)
    obs = heatmap_observations(proj, front, depth, refiner.cams, evidence, cfg.min_peak, cfg.window_mm,
                               cfg.max_window)
    return (obs.weights > 0).sum(axis=2)


def kept_by_verification(refiner: Refiner, truth: np.ndarray, evidence: HeatmapEvidence) -> np.ndarray:
    """``(P,)`` whether the refinement, given every true pose of the scene, keeps a pose within
    500 mm of each true person."""
    out = refiner(truth, np.ones(len(truth)), evidence)
    if not len(out.poses):
        return np.zeros(len(truth), bool)
    d = np.linalg.norm(out.poses[:, None] - truth[None], axis=-1).mean(axis=-1)   # (N, P)
    return (d < 500.0).any(axis=0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="universal", help="sets the heatmap geometry (no network runs)")
    parser.add_argument("--config", required=True, help="training config of the rig (configs/shelf.yaml ...)")
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=2_000_003, help="the scenes' seed (eval's test protocol)")
    parser.add_argument("--clean", action="store_true", help="heatmaps without detector noise")
    args = parser.parse_args()
    model, _ = load_model(args.model)
    rig, ds = heldout_scenes(model, load_config(args.config), args.scenes, args.seed, clean=args.clean, adapt=True)
    refiner = Refiner(rig, model.config.skeleton)
    geometry = model.config.heatmap_geometry
    peaks, kept = [], []
    for i in range(args.scenes):
        s = ds[i]
        n = int(s["num_people"])
        if n == 0:
            continue
        truth = np.asarray(s["poses"], np.float64)[:n]
        evidence = HeatmapEvidence(np.asarray(s["heatmaps"]), geometry, 0.5)
        peaks.append(peaks_per_view(refiner, truth, evidence))
        kept.append(kept_by_verification(refiner, truth, evidence))
    p, k = np.concatenate(peaks), np.concatenate(kept)
    v = (p >= refiner.config.min_joints).sum(axis=1)
    print(f"{args.config}, {args.scenes} scenes (seed {args.seed}), "
          f"{'clean' if args.clean else 'detector noise'}: {len(v)} true people")
    print("supporting views: " + ", ".join(f"{c}: {100 * np.mean(v == c):.1f} %" for c in range(len(rig) + 1)))
    print(f"recall bound, evidence in >= 2 views: {100 * np.mean(v >= 2):.1f} % "
          f"({100 * np.mean((p >= 1).sum(axis=1) >= 2):.1f} % with one joint's peak making a view)")
    print(f"recall bound, verification from the true poses: {100 * k.mean():.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
