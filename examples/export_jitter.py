"""Frame-to-frame acceleration of the tracks of a poses JSONL: raw, offline Butterworth (the
exports' default) and online One-Euro (``infer --smooth``), measured on the TRC files written.

    python examples/export_jitter.py pose2sim/poses.jsonl --fps 60 --min-frames 50
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from fastervoxelpose.exports import export, read_trc
from fastervoxelpose.io.results import Person
from fastervoxelpose.tracking.smoothing import OnlineSmoother
from fastervoxelpose.tracking.trajectories import Trajectory, load_trajectories


def acceleration_mm(positions_m: np.ndarray) -> float:
    """Mean |x[t+1] - 2 x[t] + x[t-1]| over the markers and frames of a TRC, mm per frame^2."""
    a = positions_m[2:] - 2 * positions_m[1:-1] + positions_m[:-2]
    return 1000.0 * float(np.nanmean(np.linalg.norm(a, axis=-1)))


def one_euro(track: Trajectory, fps: float) -> Trajectory:
    """The track as ``infer --smooth`` streams it."""
    smoother = OnlineSmoother(fps)
    joints = np.array([smoother.smooth(int(f), [Person(track.id, 1.0, track.skeleton, j)])[0].joints
                       if np.isfinite(j).all() else j for f, j in zip(track.frames, track.joints)])
    return track.with_joints(joints)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("jsonl")
    parser.add_argument("--fps", type=float, required=True)
    parser.add_argument("--min-frames", type=int, default=50)
    args = parser.parse_args()
    tracks = [t for t in load_trajectories(args.jsonl) if len(t.frames) >= args.min_frames]
    with tempfile.TemporaryDirectory() as tmp:
        stem = Path(tmp) / "t"
        raw = export("trc", tracks, stem.with_name("raw"), args.fps, smooth=None)
        butter = export("trc", tracks, stem.with_name("butterworth"), args.fps)
        online = export("trc", [one_euro(t, args.fps) for t in tracks], stem.with_name("one_euro"), args.fps,
                        smooth=None)
        for t, a, b, c in zip(tracks, raw, butter, online):
            r, f, o = (acceleration_mm(read_trc(p).positions) for p in (a, b, c))
            print(f"track {t.id} ({len(t.frames)} frames): raw {r:.1f} mm/frame^2, Butterworth 6 Hz {f:.1f} "
                  f"({f / r:.2f}x), One-Euro {o:.1f} ({o / r:.2f}x)")


if __name__ == "__main__":
    main()
