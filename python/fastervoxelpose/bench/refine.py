"""``fastervoxelpose bench refine``: the cost of the verification and refinement stage
(:mod:`fastervoxelpose.refine`) per person per frame, on the real Shelf rig (5 cameras), for
keypoint and heatmap evidence of 1-10 standing people, against a plain per-point loop (OpenCV
undistortion, SVD DLT, scipy Gauss-Newton per joint) that triangulates the same joints from the
same views, measured in the same run.

Target (docs/PERFORMANCE.md): <= 1 ms per person per frame on one core.
"""

from __future__ import annotations

import argparse
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..core.cameras import CameraRig
from ..core.geometry import HeatmapGeometry
from ..core.heatmap_render import render_heatmaps
from ..refine import HeatmapEvidence, KeypointEvidence, Refiner
from ..rigs.formats import load_rig
from .common import check_run_arguments, machine_summary, median_ms

__all__ = ["refine_benchmark", "per_point_triangulation"]

TARGET_MS_PER_PERSON = 1.0


def _people(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` COCO-17 people standing 1 m apart on a grid in the Shelf space, random headings."""
    local = np.array([[0, 60, 1650], [-35, 80, 1680], [35, 80, 1680], [-80, 40, 1660], [80, 40, 1660],
                      [-190, 0, 1420], [190, 0, 1420], [-240, 0, 1150], [240, 0, 1150], [-260, 40, 900],
                      [260, 40, 900], [-110, 0, 950], [110, 0, 950], [-120, 20, 500], [120, 20, 500],
                      [-120, 0, 80], [120, 0, 80]], dtype=np.float64)
    out = []
    for i in range(n):
        x, y = -1500 + 1000 * (i % 4), -1000 + 1000 * (i // 4)
        a = rng.uniform(-np.pi, np.pi)
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        out.append(local @ rot.T + [x, y, 0])
    return np.stack(out)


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


def refine_benchmark(people: tuple[int, ...] = (1, 2, 4, 8), repeats: int = 20, seed: int = 0) -> list[dict[str, Any]]:
    """Per people count: ms per frame of the refinement with keypoints and with heatmaps, and of
    the per-point baseline on the same joints."""
    rig = load_rig("builtin:shelf")
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    refiner = Refiner(rig, "coco17")
    rng = np.random.default_rng(seed)
    rows = []
    for n in people:
        truth = _people(rng, n)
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
        row = {"people": n,
               "keypoints_ms": median_ms(lambda: refiner(candidates, scores, keypoints), repeats),
               "heatmaps_ms": median_ms(lambda: refiner(candidates, scores, heatmaps), repeats),
               "per_point_ms": median_ms(lambda: per_point_triangulation(rig, px, w), max(3, repeats // 5), 1)}
        rows.append(row)
    return rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--people", type=int, nargs="+", default=[1, 2, 4, 8], help="people counts (1..10)")
    parser.add_argument("--repeats", type=int, default=20)


def run(args: argparse.Namespace) -> int:
    check_run_arguments(args.repeats)
    for n in args.people:
        check_run_arguments(args.repeats, n)
    rows = refine_benchmark(tuple(args.people), args.repeats)
    print("Verification and refinement (fastervoxelpose.refine) on the real Shelf rig (5 cameras, 1032x776), "
          f"standing people, median of {args.repeats} calls. Machine: {machine_summary()}")
    print("Baseline: a per-point loop (OpenCV undistortion, SVD DLT, scipy least squares) on the same joints, "
          "triangulation only.")
    head = (f"{'people':>6}  {'keypoints ms':>12}  {'ms/person':>9}  {'heatmaps ms':>11}  {'ms/person':>9}  "
            f"{'per-point ms':>12}  {'ratio':>6}  target")
    print(head)
    print("-" * len(head))
    for r in rows:
        n = r["people"]
        print(f"{n:6d}  {r['keypoints_ms']:12.2f}  {r['keypoints_ms'] / n:9.2f}  {r['heatmaps_ms']:11.2f}  "
              f"{r['heatmaps_ms'] / n:9.2f}  {r['per_point_ms']:12.2f}  {r['per_point_ms'] / r['keypoints_ms']:5.1f}x  "
              f"<= {TARGET_MS_PER_PERSON:.1f} ms/person")
    return 0
