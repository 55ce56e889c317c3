"""``fastervoxelpose bench refine``: the cost of the verification and refinement stage
(:mod:`fastervoxelpose.refine`) per person per frame, on the real Shelf rig (5 cameras), for
keypoint and heatmap evidence of 1-10 standing people, against a plain per-point loop (OpenCV
undistortion, SVD DLT, scipy Gauss-Newton per joint) that triangulates the same joints from the
same views, measured in the same run; and the proposal gate's recovery
(:mod:`fastervoxelpose.refine.recovery`) with keypoints, with proposals on every person but one
(who is recovered). ``--reference`` also times the stage on the numpy kernels
it had before the Rust core (:mod:`.refine_reference`), interleaved call by call with the Rust
one so that both see the same machine load.

Target (docs/PERFORMANCE.md): <= 1 ms per person per frame on one core.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from typing import Any, Callable

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..core.cameras import CameraRig
from ..core.geometry import HeatmapGeometry
from ..core.heatmap_render import render_heatmaps
from ..refine import HeatmapEvidence, KeypointEvidence, Refiner
from ..rigs.formats import load_rig
from .common import check_run_arguments, machine_summary, median_ms, standing_people
from .refine_reference import numpy_kernels

__all__ = ["refine_benchmark", "per_point_triangulation"]

TARGET_MS_PER_PERSON = 1.0


def per_point_triangulation(rig: CameraRig, pixels: np.ndarray, weights: np.ndarray,
                            exact: bool = False) -> np.ndarray:
    """The slow, obvious triangulation: one joint at a time, OpenCV undistortion, the homogeneous
    DLT by SVD, then scipy's least squares on the reprojection residual (undistorted normalised
    coordinates x focal, weighted).

    Args:
        rig: the cameras.
        pixels: ``(N, V, 2)`` image pixels of each joint in each view.
        weights: ``(N, V)``; a view with weight 0 is not used.
        exact: converge everything (OpenCV undistortion to 1e-12, least squares to 1e-14): the
            reference the tests hold the kernels to. Else the work the fast stage does (OpenCV's
            default undistortion, 4 residual evaluations): the benchmark's baseline.

    Returns:
        ``(N, 3)`` world mm; NaN for a joint with fewer than two views.
    """
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    out = np.full((len(pixels), 3), np.nan)
    for n, (px, w) in enumerate(zip(pixels, weights)):
        views = [v for v in range(len(rig)) if w[v] > 0]
        if len(views) < 2:
            continue
        rows, normal = [], {}
        for v in views:
            cam = rig[v]
            point = px[v].reshape(1, 1, 2)
            normal[v] = (cv2.undistortPoints(point, cam.K, cam.dist, criteria=criteria) if exact
                         else cv2.undistortPoints(point, cam.K, cam.dist)).ravel()
            P = np.hstack([cam.R, cam.tvec[:, None]])
            rows += [w[v] * (normal[v][0] * P[2] - P[0]), w[v] * (normal[v][1] * P[2] - P[1])]
        X = np.linalg.svd(np.array(rows))[2][-1]

        def residual(X: np.ndarray) -> np.ndarray:
            r = []
            for v in views:
                cam = rig[v]
                p = cam.R @ (X - cam.centre)
                r += list(np.sqrt(w[v]) * (normal[v] - p[:2] / p[2]) * [cam.fx, cam.fy])
            return np.array(r)
        limits = dict(xtol=1e-14, ftol=1e-14, gtol=1e-14) if exact else dict(max_nfev=4)
        out[n] = least_squares(residual, X[:3] / X[3], **limits).x  # type: ignore[arg-type]
    return out


def rust_and_numpy_median_ms(call: Callable[[], object], repeats: int, warmup: int = 2) -> tuple[float, float]:
    """Median ms of ``call`` on the Rust kernels and on the numpy ones (:func:`numpy_kernels`),
    alternating call by call."""
    times: tuple[list[float], list[float]] = ([], [])
    for i in range(warmup + repeats):
        for which in (0, 1):
            with numpy_kernels() if which else contextlib.nullcontext():
                start = time.perf_counter()
                call()
                elapsed = 1e3 * (time.perf_counter() - start)
            if i >= warmup:
                times[which].append(elapsed)
    return statistics.median(times[0]), statistics.median(times[1])


def refine_benchmark(people: tuple[int, ...] = (1, 2, 4, 8), repeats: int = 20, seed: int = 0,
                     reference: bool = False) -> list[dict[str, Any]]:
    """Per people count: ms per frame of the refinement with keypoints and with heatmaps, of the
    gate's recovery (``recovery_ms``) and of the per-point baseline on the same joints; with ``reference``, also of the refinement on the
    numpy kernels (``keypoints_numpy_ms``, ``heatmaps_numpy_ms``), interleaved with the Rust one."""
    rig = load_rig("builtin:shelf")
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    refiner = Refiner(rig, "coco17")
    gated = Refiner(rig, "coco17", root_joints=(11, 12))
    rng = np.random.default_rng(seed)
    rows = []
    for n in people:
        truth = standing_people(n, rng)
        candidates = truth + rng.normal(0, 35, truth.shape)
        scores = np.linspace(0.9, 0.5, n)
        pixels, ok = zip(*(cam.project(truth.reshape(-1, 3)) for cam in rig))
        views = [np.concatenate([np.where(o[:, None], p, 0), o[:, None]], axis=1).reshape(n, 17, 3)
                 for p, o in zip(pixels, ok)]
        keypoints = KeypointEvidence.from_detections(views, "coco17", "coco17")
        heatmaps = HeatmapEvidence(render_heatmaps([v[..., :2] for v in views], [geometry] * len(rig)), geometry,
                                   peak_offset=0.5)
        px = np.stack(pixels, axis=1)                       # (n * 17, V, 2)
        w = np.stack(ok, axis=1).astype(float)
        row: dict[str, Any] = {"people": n}
        for name, evidence in (("keypoints", keypoints), ("heatmaps", heatmaps)):
            def stage(evidence: KeypointEvidence | HeatmapEvidence = evidence) -> object:
                return refiner(candidates, scores, evidence)
            if reference:
                row[f"{name}_ms"], row[f"{name}_numpy_ms"] = rust_and_numpy_median_ms(stage, repeats)
            else:
                row[f"{name}_ms"] = median_ms(stage, repeats)
        roots = truth[:, [11, 12]].mean(axis=1)[1:]          # everyone's root but the first person's
        gate = gated.proposal_gate(keypoints)
        assert gate is not None  # keypoints and root joints: a gate
        row["recovery_ms"] = median_ms(lambda: gate.recover(roots), repeats)
        row["per_point_ms"] = median_ms(lambda: per_point_triangulation(rig, px, w), max(3, repeats // 5), 1)
        rows.append(row)
    return rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--people", type=int, nargs="+", default=[1, 2, 4, 8], help="people counts (1..10)")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--reference", action="store_true",
                        help="also time the stage on its numpy kernels (before the Rust core), interleaved")


def run(args: argparse.Namespace) -> int:
    check_run_arguments(args.repeats)
    for n in args.people:
        check_run_arguments(args.repeats, n)
    rows = refine_benchmark(tuple(args.people), args.repeats, reference=args.reference)
    print("Verification and refinement (fastervoxelpose.refine) on the real Shelf rig (5 cameras, 1032x776), "
          f"standing people, median of {args.repeats} calls, one thread. Machine: {machine_summary()}")
    print("Recovery: the proposal gate's proposals from the 2D people no proposal explains (keypoints, "
          "proposals on every person but one).")
    print("Baseline: a per-point loop (OpenCV undistortion, SVD DLT, scipy least squares) on the same joints, "
          "triangulation only.")
    if args.reference:
        print("numpy: the same stage on its numpy kernels (before the Rust core), interleaved call by call.")
    numpy_head = f"  {'numpy ms/p':>10}  {'x':>5}" if args.reference else ""
    head = (f"{'people':>6}  {'keypoints ms':>12}  {'ms/person':>9}{numpy_head}  {'heatmaps ms':>11}  "
            f"{'ms/person':>9}{numpy_head}  {'recovery ms':>11}  {'per-point ms':>12}  {'ratio':>6}  target")
    print(head)
    print("-" * len(head))
    for r in rows:
        n = r["people"]
        cells = []
        for name in ("keypoints", "heatmaps"):
            cell = f"{r[f'{name}_ms']:{12 if name == 'keypoints' else 11}.2f}  {r[f'{name}_ms'] / n:9.2f}"
            if args.reference:
                cell += f"  {r[f'{name}_numpy_ms'] / n:10.2f}  {r[f'{name}_numpy_ms'] / r[f'{name}_ms']:4.1f}x"
            cells.append(cell)
        print(f"{n:6d}  {cells[0]}  {cells[1]}  {r['recovery_ms']:11.2f}  {r['per_point_ms']:12.2f}  "
              f"{r['per_point_ms'] / r['keypoints_ms']:5.1f}x  <= {TARGET_MS_PER_PERSON:.1f} ms/person")
    return 0
