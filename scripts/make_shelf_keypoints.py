"""A Shelf-style keypoint folder: OpenPose JSON per camera and frame, for timing ``infer`` on five
views with several people (issue 20 asks for >= 25 frames/s on such folders; the shared data hold
only 3 frames of real Shelf detections).

People: the package's held-out mocap (CMU trial 131_03, COCO-17, never used in training), each
playing the trial forwards and back from its own offset, standing at fixed, separated spots of the
Shelf space with their own headings. They are projected through the real Shelf calibration
(packaged as ``builtin:shelf``);
each 2D joint gets Gaussian pixel noise and a score, a small share is dropped (score 0) like a
detector's misses, and joints outside the image are left out. The 3D poses are saved beside the
folders (``truth.npz``) so that the output can be scored.

    python scripts/make_shelf_keypoints.py out/shelf_keypoints --frames 300 --people 4
    fastervoxelpose infer --rig builtin:shelf --keypoints out/shelf_keypoints --skeleton coco17 \\
        --model universal_cpu --threads 2 --out shelf.jsonl
"""

from __future__ import annotations

import argparse
import json
from importlib import resources
from pathlib import Path

import numpy as np

from fastervoxelpose.rigs.formats import load_rig

#: the package's held-out mocap (the demo's), found where the package is installed, wheel or source
HOLDOUT = resources.files("fastervoxelpose") / "data" / "demo" / "holdout_131_03_coco17.npz"
#: where the people stand (x, y mm in the Shelf space, centre (450, -320)), at least 1.2 m apart
SPOTS = [(-900.0, -1400.0), (1300.0, -900.0), (-500.0, 900.0), (1700.0, 1100.0), (-2200.0, -200.0),
         (400.0, -2500.0), (2600.0, -2300.0), (-1800.0, 2200.0)]


def scene_sequence(frames: int, people: int, seed: int) -> np.ndarray:
    """``(frames, people, 17, 3)`` world mm."""
    with resources.as_file(HOLDOUT) as path, np.load(path) as z:
        pool = z["poses"].astype(np.float64)
    bounce = np.concatenate([np.arange(len(pool)), np.arange(len(pool) - 2, 0, -1)])
    rng = np.random.default_rng(seed)
    out = np.zeros((frames, people, 17, 3))
    for p in range(people):
        offset, yaw = int(rng.integers(len(bounce))), rng.uniform(-np.pi, np.pi)
        rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        poses = pool[bounce[(offset + np.arange(frames)) % len(bounce)]]
        root = (poses[0, 11] + poses[0, 12]) / 2
        out[:, p] = (poses - [root[0], root[1], 0]) @ rot.T + [SPOTS[p][0] + 450.0, SPOTS[p][1] - 320.0, 0]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--people", type=int, default=4, choices=range(1, len(SPOTS) + 1))
    parser.add_argument("--noise-px", type=float, default=3.0, help="std of the 2D joints' pixel noise")
    parser.add_argument("--drop", type=float, default=0.05, help="share of joints a detector misses")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rig", default="builtin:shelf", help="the cameras (default: the packaged Shelf rig)")
    args = parser.parse_args()
    rig = load_rig(args.rig)
    truth = scene_sequence(args.frames, args.people, args.seed)
    rng = np.random.default_rng(args.seed + 1)
    for cam in rig:
        folder = args.out / f"{cam.name}_json"
        folder.mkdir(parents=True, exist_ok=True)
        w, h = cam.image_size
        for f in range(args.frames):
            pixels, in_front = cam.project(truth[f].reshape(-1, 3))
            pixels = pixels.reshape(args.people, 17, 2) + rng.normal(0, args.noise_px, (args.people, 17, 2))
            score = rng.uniform(0.6, 0.95, (args.people, 17))
            seen = in_front.reshape(args.people, 17) & (pixels[..., 0] >= 0) & (pixels[..., 0] < w) \
                & (pixels[..., 1] >= 0) & (pixels[..., 1] < h) & (rng.random((args.people, 17)) >= args.drop)
            people = []
            for p in range(args.people):
                if seen[p].sum() < 3:
                    continue
                flat = np.where(seen[p][:, None], np.concatenate([pixels[p], score[p][:, None]], 1), 0.0)
                people.append({"person_id": [-1], "pose_keypoints_2d": [round(float(v), 2) for v in flat.ravel()]})
            (folder / f"shelf.{f:04d}.json").write_text(json.dumps({"version": 1.3, "people": people}))
    np.savez_compressed(args.out / "truth.npz", poses=truth.astype(np.float32))
    print(f"wrote {args.frames} frames x {len(rig)} views of {args.people} people to {args.out}")


if __name__ == "__main__":
    main()
