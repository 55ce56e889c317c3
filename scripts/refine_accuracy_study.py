"""Where the refined joints' error comes from, on synthetic validation scenes (docs/MODEL_ZOO.md,
"Why refined poses are 25-30 mm off on clean scenes").

Runs a shipped model once per **validation** scene (seed 1000003 by default; never tune on the
held-out test seed) and prints, per joint and per number of views a joint was triangulated from,
the error of

* ``network``: the network's joints;
* ``refine (network kept)``: refinement with ``single_view_rays=False`` (a joint no two views
  agree on keeps the network's position: the behaviour before the one-view rays);
* ``refine``: the shipped refinement;
* ``oracle``: the shipped refinement started from the true poses on the same heatmaps (what the
  heatmaps allow when the network is perfect);
* ``oracle, exact heatmaps``: the same with Gaussians centred on the exact projections instead
  of the reference's ``floor(coordinate)`` (clean only: what the rendering's quantisation costs).

With ``--evidence keypoints`` the refinement reads the 2D people each scene's heatmaps were drawn
from, as ``infer --keypoints`` reads a detector's (``eval --evidence keypoints``); the exact-heatmap
oracle and the peaks' bias are then left out (the 2D people are already exact).

Predictions are matched to the nearest true person (mean joint distance < 500 mm), as MPJPE@500.
It also prints how many views see each true joint, and the mean signed 2D error of the oracle's
sub-pixel peaks (image pixels; a bias of the peak convention would show here).

    python scripts/refine_accuracy_study.py --config configs/shelf.yaml --scenes 30 --clean
    python scripts/refine_accuracy_study.py --config configs/shelf.yaml --scenes 60 --evidence keypoints
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from fastervoxelpose.core.heatmap_render import image_visibility, render_heatmaps
from fastervoxelpose.core.skeletons import get_skeleton
from fastervoxelpose.refine import Evidence, HeatmapEvidence, KeypointEvidence, RefineConfig, Refiner
from fastervoxelpose.refine.association import heatmap_observations, pose_pixels
from fastervoxelpose.runtime.loading import load_model
from fastervoxelpose.training.config import load_config
from fastervoxelpose.training.data import heldout_scenes


def matched_errors(poses: np.ndarray, truth: np.ndarray, views: np.ndarray | None
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-joint errors ``(M, J)`` of the predictions within 500 mm of a true person (and their
    views ``(M, J)``)."""
    if not len(poses) or not len(truth):
        return np.zeros((0, truth.shape[1])), (None if views is None else np.zeros((0, truth.shape[1]), int))
    d = np.linalg.norm(poses[:, None] - truth[None], axis=-1).mean(axis=-1)
    best, ok = d.argmin(axis=1), d.min(axis=1) < 500.0
    errors = np.linalg.norm(poses[ok] - truth[best[ok]], axis=-1)
    return errors, (None if views is None else views[ok])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="universal")
    parser.add_argument("--config", required=True, help="training config of the rig (configs/shelf.yaml ...)")
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=1_000_003, help="validation scenes (not the test seed)")
    parser.add_argument("--clean", action="store_true", help="heatmaps without detector noise")
    parser.add_argument("--evidence", choices=("heatmaps", "keypoints"), default="heatmaps",
                        help="what the refinement reads: the heatmaps, or the 2D people they were drawn from")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, _ = load_model(args.model)
    tcfg = load_config(args.config)
    keypoints = args.evidence == "keypoints"
    rig, ds = heldout_scenes(model, tcfg, args.scenes, args.seed, clean=args.clean, adapt=True, keypoints=keypoints)
    geometry, skeleton = model.config.heatmap_geometry, model.config.skeleton
    names = get_skeleton(skeleton).joints
    refiners = {"refine (network kept)": Refiner(rig, skeleton, RefineConfig(single_view_rays=False)),
                "refine": Refiner(rig, skeleton)}
    oracle = refiners["refine"]
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ["network", *refiners, "oracle", "oracle, exact heatmaps"]}
    views: dict[str, list[np.ndarray]] = {k: [] for k in rows if k != "network"}
    seen, bias = [], []
    for i in range(args.scenes):
        s = ds[i]
        n = int(s["num_people"])
        truth = np.asarray(s["poses"], np.float64)[:n]
        evidence: Evidence = (KeypointEvidence(np.asarray(s["keypoint_pixels"]), np.asarray(s["keypoint_scores"]))
                              if keypoints else HeatmapEvidence(np.asarray(s["heatmaps"]), geometry, 0.5))
        with torch.no_grad():
            out = model(torch.from_numpy(s["heatmaps"][None]), rig)
        valid = out.valid[0].numpy()
        poses, scores = out.poses[0].numpy()[valid].astype(np.float64), out.scores[0].numpy()[valid]
        e, _ = matched_errors(poses, truth, None)
        rows["network"].append(e)
        for name, refiner in refiners.items():
            r = refiner(poses, scores, evidence)
            e, v = matched_errors(r.poses, truth, r.views)
            rows[name].append(e)
            views[name].append(v)
        heatmap_sets = [("oracle", evidence)]
        if args.clean and not keypoints:
            pixels, visible = zip(*(cam.project(truth.reshape(-1, 3)) for cam in rig))
            exact = render_heatmaps([p.reshape(n, -1, 2) for p in pixels], [geometry] * len(rig),
                                    tcfg.data.heatmap_sigma, visible=[v.reshape(n, -1) for v in visible],
                                    subpixel=True)
            heatmap_sets.append(("oracle, exact heatmaps", HeatmapEvidence(exact, geometry)))
        for name, ev in heatmap_sets:
            r = oracle(truth, np.ones(n), ev)
            e, v = matched_errors(r.poses, truth, r.views)
            rows[name].append(e)
            views[name].append(v)
        proj, front, depth = pose_pixels(oracle.cams, truth)
        seen.append((np.stack([image_visibility(proj[:, v], geometry) for v in range(len(rig))], 1) & front).sum(1))
        if isinstance(evidence, HeatmapEvidence):
            cfg = oracle.config
            obs = heatmap_observations(proj, front, depth, oracle.cams, evidence, cfg.min_peak, cfg.window_mm,
                                       cfg.max_window)
            bias.append((obs.pixels - proj)[obs.weights > 0])
    print(f"{args.model} on {args.config}, {args.scenes} validation scenes (seed {args.seed}), "
          f"{'clean' if args.clean else 'detector noise'}, {args.evidence}")
    seen_all = np.concatenate(seen).ravel()
    print("true joints seen by n views: " + ", ".join(f"{c}: {100 * np.mean(seen_all == c):.1f} %"
                                                       for c in range(len(rig) + 1)))
    if bias:
        b = np.concatenate(bias)
        print(f"oracle peaks' mean signed 2D error: x {b[:, 0].mean():+.2f} px, y {b[:, 1].mean():+.2f} px "
              f"(mean distance {np.linalg.norm(b, axis=1).mean():.2f} px)")
    print("\n| joint | " + " | ".join(k for k in rows if rows[k]) + " |")
    print("|---|" + "---|" * sum(1 for k in rows if rows[k]))
    errors = {k: np.concatenate(v) for k, v in rows.items() if v}
    for j, name in enumerate(names):
        print(f"| {name} | " + " | ".join(f"{e[:, j].mean():.1f}" for e in errors.values()) + " |")
    print("| **MPJPE** | " + " | ".join(f"**{e.mean():.1f}**" for e in errors.values()) + " |")
    views = {k: v for k, v in views.items() if v}
    print("\nby the views a joint was placed from (share of joints, mean error mm):\n")
    print("| views | " + " | ".join(views) + " |")
    print("|---|" + "---|" * len(views))
    for c in range(len(rig) + 1):
        cells = []
        for name in views:
            v, e = np.concatenate(views[name]), errors[name]
            m = v == c
            cells.append(f"{100 * m.mean():.1f} %, {e[m].mean():.1f}" if m.any() else "-")
        print(f"| {c} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
