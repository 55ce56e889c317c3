"""``fastervoxelpose track-eval``: id switches and CLEAR-MOT scores of the tracker on synthetic mocap crossings."""

from __future__ import annotations

import argparse
import time
from typing import Any, Callable, Sequence

from ..evaluation.tracking import (DEFAULT_MOCAP, DetectionNoise, SequenceConfig, Tracker, evaluate,
                                   greedy_root_tracker, load_trajectories, pose_tracker, table)
from ..tracking.tracker import TrackerConfig


# --- command line ---------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--separations", nargs="+", type=float, default=[1.0, 0.5, 0.3, 0.2], metavar="M",
                        help="minimum separations to study, metres (default: 1.0 0.5 0.3 0.2)")
    parser.add_argument("--sequences", type=int, default=20, help="sequences per separation (default: 20)")
    parser.add_argument("--people", type=int, default=4, help="people per sequence (default: 4)")
    parser.add_argument("--frames", type=int, default=150, help="frames per sequence at 30 fps (default: 150)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--miss", type=float, default=DetectionNoise.miss_probability,
                        help="fraction of missed detections (default: %(default)s)")
    parser.add_argument("--false-positives", type=float, default=DetectionNoise.false_positives,
                        help="false positives per frame, Poisson mean (default: %(default)s)")
    parser.add_argument("--joint-noise", type=float, default=DetectionNoise.joint_mm,
                        help="per-joint error std, mm (default: %(default)s)")
    parser.add_argument("--root-noise", type=float, default=DetectionNoise.root_mm,
                        help="per-detection error std, mm (default: %(default)s)")
    parser.add_argument("--miss-burst", type=float, default=DetectionNoise.miss_burst,
                        help="mean length of a run of missed frames (default: %(default)s)")
    parser.add_argument("--roots-from-joints", action="store_true",
                        help="detection roots are the noisy poses' mid-hips (default: apart from the joints, "
                             "like the model's proposal centres)")
    parser.add_argument("--tracker", nargs="+", default=[], metavar="FIELD=VALUE",
                        help="TrackerConfig fields for the PoseTracker rows, e.g. measurement_mm=80 bone_sigma_mm=70")
    parser.add_argument("--no-baselines", action="store_true",
                        help="only the full tracker (not also its position-only variant and the greedy nearest-root one)")
    parser.add_argument("--mocap", default=str(DEFAULT_MOCAP), help="folder of CMU mocap trials (BVH, ASF/AMC)")


def run(args: argparse.Namespace) -> int:
    for name in ("sequences", "people", "frames"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}: expected a positive integer, got {getattr(args, name)}")
    if any(s < 0 for s in args.separations):
        raise ValueError(f"--separations: expected distances >= 0 m, got {args.separations}")
    fields = _tracker_fields(args.tracker)
    suffix = "".join(f", {k}={v:g}" for k, v in fields.items())
    trackers: dict[str, Callable[[], Tracker]] = {f"PoseTracker{suffix}": pose_tracker(TrackerConfig(**fields))}
    if not args.no_baselines:
        trackers[f"PoseTracker{suffix}, min_hits=1"] = pose_tracker(TrackerConfig(**{**fields, "min_hits": 1}))
        trackers[f"PoseTracker{suffix}, position only"] = pose_tracker(TrackerConfig(**{
            **fields, "bone_weight": 0.0, "bone_gate": float("inf"), "shape_weight": 0.0,
            "shape_gate_mm": float("inf")}))
        trackers["greedy nearest root"] = greedy_root_tracker()
    if args.miss_burst < 1:
        raise ValueError(f"--miss-burst: expected a mean run length >= 1 frame, got {args.miss_burst}")
    if not 0 <= args.miss < 1:
        raise ValueError(f"--miss: expected a fraction in [0, 1), got {args.miss}")
    noise = DetectionNoise(root_mm=args.root_noise, joint_mm=args.joint_noise, miss_probability=args.miss,
                           miss_burst=args.miss_burst, false_positives=args.false_positives,
                           roots_from_joints=args.roots_from_joints)
    config = SequenceConfig(people=args.people, frames=args.frames)
    start = time.perf_counter()
    results = evaluate([1000.0 * s for s in args.separations], trackers, args.sequences, config, noise, args.seed,
                       load_trajectories(args.mocap))
    print(table(results))
    print(f"\n{args.sequences} sequences x {args.people} people x {args.frames} frames per separation; "
          f"noise: root {noise.root_mm:g} mm, joints {noise.joint_mm:g} mm, misses {noise.miss_probability:g} "
          f"(bursts of {noise.miss_burst:g}), false positives {noise.false_positives:g}/frame, roots "
          f"{'from the joints' if noise.roots_from_joints else 'apart from the joints'}; "
          f"match threshold 500 mm; {time.perf_counter() - start:.1f} s")
    return 0


def _tracker_fields(items: Sequence[str]) -> dict[str, Any]:
    """``["measurement_mm=80", ...]`` -> TrackerConfig keyword arguments (ints stay ints)."""
    import dataclasses

    known = {f.name: f.type for f in dataclasses.fields(TrackerConfig)}
    out: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in known:
            raise ValueError(f"--tracker: expected FIELD=VALUE with FIELD one of {sorted(known)}, got {item!r}")
        try:
            out[name] = int(value) if known[name] in ("int", int) else float(value)
        except ValueError:
            raise ValueError(f"--tracker: {name}: expected a number, got {value!r}") from None
    TrackerConfig(**out)  # checks the values, naming the field
    return out


