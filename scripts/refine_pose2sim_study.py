"""The refinement study on the real Pose2Sim trial (docs/MODEL_ZOO.md, "Verification and refinement").

Reads the npz files written by ``fastervoxelpose infer --npz`` on the Pose2Sim balancing trial and
prints, per file: frames with the participant, frames with at most two people, the MPJPE of the
participant against Pose2Sim's own triangulation (its ``.trc``, a method output, not ground truth)
on the 13 joints both have, and the mean reprojection error against the OpenPose detections of
ours and of the ``.trc`` (same detections, same joints, same views).

    python scripts/refine_pose2sim_study.py /tmp/p2s_universal_none.npz /tmp/p2s_universal_full.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from fastervoxelpose.io.keypoints import OpenPoseFolders, to_model_joints
from fastervoxelpose.rigs.formats import load_rig

P2S = Path("../shared/data/pose2sim_balancing")
TRIAL = P2S / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"
TRC = TRIAL / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100.trc"
#: COCO-17 joint -> TRC marker column (RHip RKnee RAnkle ... LWrist, see the .trc header)
COCO_TO_TRC = {0: 14, 5: 18, 6: 15, 7: 19, 8: 16, 9: 20, 10: 17, 11: 6, 12: 0, 13: 7, 14: 1, 15: 8, 16: 2}
JOINTS = np.array(sorted(COCO_TO_TRC))


def read_trc_world(path: Path) -> np.ndarray:
    """``(F, 13, 3)`` world mm of the COCO-17 joints in :data:`JOINTS` order: TRC axes (X, Y up,
    Z) in metres are (y, z, x) of the calibration frame."""
    rows = [line.split("\t") for line in path.read_text().splitlines()[5:] if line.strip()]
    data = np.array([[float(v) for v in r[2:2 + 63]] for r in rows]).reshape(len(rows), 21, 3)
    markers = data[:, [COCO_TO_TRC[j] for j in JOINTS]]
    return 1000.0 * markers[..., [2, 0, 1]]


def reprojection_px(rig, points: np.ndarray, detections: list[np.ndarray]) -> list[float]:
    """Per view and joint the pixel distance of ``points`` ``(13, 3)`` to the detection of the 2D
    person nearest to their projection (joints with score > 0.1)."""
    out = []
    for cam, det in zip(rig, detections):
        if not len(det):
            continue
        px, ok = cam.project(points)
        pix, score = to_model_joints(det, "body25b", "coco17", 0.1)
        pix, score = pix[:, JOINTS], score[:, JOINTS]
        d = np.linalg.norm(pix - px[None], axis=-1)
        d = np.where((score > 0) & ok[None], d, np.nan)
        best = np.nanargmin(np.nanmedian(np.where(np.isfinite(d), d, np.inf), axis=1))
        out.extend(d[best][np.isfinite(d[best])].tolist())
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("npz", nargs="+", help="'fastervoxelpose infer --npz' outputs on the trial")
    args = parser.parse_args(argv)
    rig = load_rig(P2S / "S00_Calibration" / "Calib_qualisys.toml")
    truth = read_trc_world(TRC)
    folders = OpenPoseFolders.open([TRIAL / "pose" / f"cam0{i}_json" for i in range(1, 5)], joints=25)
    trc_reproj = []
    for f in folders.frames:
        trc_reproj.extend(reprojection_px(rig, truth[f], folders.read(f)))
    print(f"Pose2Sim .trc: mean reprojection error against the OpenPose detections {np.mean(trc_reproj):.1f} px "
          f"(median {np.median(trc_reproj):.1f}) over {len(trc_reproj)} joint-views")
    for path in args.npz:
        z = np.load(path)
        frames, poses = z["frames"], z["poses"]
        counts = np.isfinite(poses[..., 0, 0]).sum(axis=1)
        found, errors, reproj = 0, [], []
        for i, f in enumerate(frames):
            people = poses[i][np.isfinite(poses[i, :, 0, 0])][:, JOINTS]
            if not len(people):
                continue
            mpjpe = np.linalg.norm(people - truth[f][None], axis=-1).mean(axis=1)
            best = int(np.argmin(mpjpe))
            if mpjpe[best] < 500:
                found += 1
                errors.append(mpjpe[best])
                reproj.extend(reprojection_px(rig, people[best], folders.read(int(f))))
        n = len(frames)
        print(f"{path}: {n} frames; people per frame {counts.min()}-{counts.max()}; participant (MPJPE < 500 mm) "
              f"in {100 * found / n:.0f}% of frames; <= 2 people in {100 * np.mean(counts <= 2):.0f}%; "
              f"exactly 1 in {100 * np.mean(counts == 1):.0f}%; MPJPE vs .trc (13 joints) mean "
              f"{np.mean(errors):.1f} mm, median {np.median(errors):.1f}; reprojection error {np.mean(reproj):.1f} px "
              f"(median {np.median(reproj):.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
