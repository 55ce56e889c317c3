"""The people a model's proposals miss on clean synthetic validation scenes, and why
(docs/MODEL_ZOO.md, "With a keypoint detector's 2D people").

Runs a shipped model once per **validation** scene (seed 1000003; never the test seed) and prints,
for every true person no network pose comes within 500 mm of (mean joint distance): its root,
its distance to the nearest other person and to the nearest proposal, and the joints of its 2D
person in each view (the 2D people the scene's heatmaps were drawn from; 0 where the view does
not show it).

    python scripts/missed_people_study.py --config configs/shelf.yaml --scenes 100
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from fastervoxelpose.runtime.loading import load_model
from fastervoxelpose.training.config import load_config
from fastervoxelpose.training.data import heldout_scenes


def joints_shown(pixels: np.ndarray, projected: np.ndarray, tolerance_px: float = 5.0) -> int:
    """Joints of the 2D person ``pixels`` ``(P, J, 2)`` (NaN: not shown) at ``projected`` ``(J, 2)``."""
    d = np.linalg.norm(pixels - projected[None], axis=-1)                     # (P, J)
    shown = np.isfinite(d)
    mean = np.where(shown.any(axis=1), np.where(shown, d, 0.0).sum(axis=1) / np.maximum(shown.sum(axis=1), 1), np.inf)
    if not len(mean) or not np.isfinite(mean).any():
        return 0
    best = int(np.argmin(mean))
    return int(shown[best].sum()) if mean[best] < tolerance_px else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="universal")
    parser.add_argument("--config", required=True, help="training config of the rig (configs/shelf.yaml ...)")
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1_000_003, help="validation scenes (not the test seed)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, _ = load_model(args.model)
    rig, ds = heldout_scenes(model, load_config(args.config), args.scenes, args.seed, clean=True, adapt=True,
                             keypoints=True)
    centre = np.asarray(model.config.space.center_mm)[:2]
    root_joints = list(model.config.root_joints)
    missed = total = 0
    for i in range(args.scenes):
        s = ds[i]
        with torch.no_grad():
            out = model(torch.from_numpy(s["heatmaps"][None]), rig)
        valid = out.valid[0].numpy()
        poses, proposals = out.poses[0].numpy()[valid], out.roots[0].numpy()
        truth = np.asarray(s["poses"], np.float64)[:int(s["num_people"])]
        roots = truth[:, root_joints].mean(axis=1)
        for p, (person, root) in enumerate(zip(truth, roots)):
            total += 1
            if len(poses) and np.linalg.norm(poses - person, axis=-1).mean(axis=-1).min() < 500.0:
                continue
            missed += 1
            others = np.delete(np.linalg.norm(roots[:, :2] - root[:2], axis=1), p)
            shown = [joints_shown(s["keypoint_pixels"][v], cam.project(person)[0]) for v, cam in enumerate(rig)]
            print(f"scene {i}: root ({root[0]:.0f}, {root[1]:.0f}) mm, {np.linalg.norm(root[:2] - centre):.0f} mm "
                  f"from the centre; nearest person {others.min() if len(others) else np.inf:.0f} mm, nearest "
                  f"proposal {np.linalg.norm(proposals[:, :2] - root[:2], axis=1).min():.0f} mm; joints shown "
                  f"per view {shown}")
    print(f"{missed} of {total} people missed by the network (no pose within 500 mm)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
