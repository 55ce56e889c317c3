"""Evaluation of a model on held-out synthetic scenes, Panoptic, Shelf/Campus and detection inputs.

:func:`evaluate_samples` runs a model over samples ``{"heatmaps", "poses", "visibility",
"num_people"}`` (the training datasets' layout) and returns the metrics of
:mod:`fastervoxelpose.evaluation.metrics`: Panoptic AP / recall / MPJPE@500 for any skeleton, PCP3D for
COCO-17 models (the ground truth goes through the same COCO-17 -> Shelf-14 conversion as the
prediction, every person counted as one actor), and the detection (HDN) metrics.
:func:`evaluate_shelf_campus` follows docs/METHOD.md §12.2 on the real Shelf/Campus ground truth with
heatmaps from the 2D detection pickle. ``fastervoxelpose eval`` (:func:`run`) prints a table and
writes JSON.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Iterable, Iterator, Sequence

import numpy as np
import torch

from ..core.cameras import CameraRig
from ..core.skeletons import coco17_to_shelf14, pose_root
from ..models import FasterVoxelPose
from ..models.losses import box_targets
from ..refine import REFINE_MODES, Evidence, HeatmapEvidence, KeypointEvidence, Refiner, check_mode
from .metrics import PCP3D, PanopticAP, detection_metrics

__all__ = ["evaluate_samples", "evaluate_stages", "pose_matches", "evaluate_shelf_campus", "batches",
           "format_table", "finite_or_none"]

log = logging.getLogger(__name__)


def batches(dataset: Any, batch_size: int) -> Iterator[list[dict[str, Any]]]:
    """Consecutive samples of a map-style dataset (or any iterable) in lists of ``batch_size``."""
    chunk: list[dict[str, Any]] = []
    items: Iterable = (dataset[i] for i in range(len(dataset))) if hasattr(dataset, "__getitem__") else dataset
    for item in items:
        chunk.append(item)
        if len(chunk) == batch_size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


@torch.no_grad()
def evaluate_samples(model: FasterVoxelPose, rig: CameraRig, samples: Iterable[list[dict[str, Any]]],
                     pcp_head: str | None = "shelf", rank_by: str = "scores", refine: str = "none",
                     heatmap_peak_offset: float = 0.5) -> dict[str, float]:
    """Metrics of ``model`` over batches of samples (see the module docstring).

    Args:
        pcp_head: the head rule of the PCP3D conversion for COCO-17 models, None to skip PCP.
        rank_by: the AP ranking score, ``"scores"`` (the detector's, this model's output score)
            or ``"joint_confidence"`` (the reference's JLN mean softmax peak).
        refine: the poses of the network alone (``"none"``, the default here: training's
            validation measures the network), or verified / refined with the samples' heatmaps
            (``"verify"``, ``"full"``; :mod:`fastervoxelpose.refine`).
        heatmap_peak_offset: see :class:`fastervoxelpose.refine.HeatmapEvidence` (0.5: heatmaps
            rendered the reference's way, as the synthetic and Panoptic samples are).
    """
    return evaluate_stages(model, rig, samples, (refine,), pcp_head, rank_by, heatmap_peak_offset)[refine]


def pose_matches(poses: np.ndarray, scores: np.ndarray, truth: np.ndarray, threshold_mm: float = 500.0) -> int:
    """How many of a frame's predicted poses ``(K, J, 3)`` match a true person ``(G, J, 3)``
    within ``threshold_mm`` MPJPE, one to one, best score first (precision@500 = matches over
    predictions)."""
    if not len(poses) or not len(truth):
        return 0
    errors = np.linalg.norm(poses[:, None] - truth[None], axis=-1)
    errors = np.where(np.isfinite(errors), errors, np.nan)
    with np.errstate(invalid="ignore"):
        mpjpe = np.nanmean(errors, axis=-1)
    mpjpe = np.where(np.isfinite(mpjpe), mpjpe, np.inf)
    taken: set[int] = set()
    for k in np.argsort(-np.asarray(scores), kind="stable"):
        free = [g for g in np.argsort(mpjpe[k]) if g not in taken and mpjpe[k, g] < threshold_mm]
        if free:
            taken.add(int(free[0]))
    return len(taken)


@torch.no_grad()
def evaluate_stages(model: FasterVoxelPose, rig: CameraRig, samples: Iterable[list[dict[str, Any]]],
                    stages: Sequence[str] = REFINE_MODES, pcp_head: str | None = "shelf", rank_by: str = "scores",
                    heatmap_peak_offset: float = 0.5) -> dict[str, dict[str, float]]:
    """:func:`evaluate_samples` for several refinement ``stages`` (``"none"``, ``"verify"``,
    ``"full"``) from one network run per batch: ``{stage: metrics}``. The refinement reads a
    sample's ``"keypoint_pixels"`` / ``"keypoint_scores"`` where it has them (a 2D detector's
    people), else its heatmaps."""
    for stage in stages:
        check_mode(stage, "refine")
    was_training = model.training
    model.eval()
    cfg = model.config
    refiner = Refiner(rig, cfg.skeleton, root_joints=cfg.root_joints) if any(s != "none" for s in stages) else None
    aps = {s: PanopticAP() for s in stages}
    pcps = {s: PCP3D(num_actors=1, head=pcp_head, average_actors=(0,)) for s in stages} \
        if (cfg.skeleton == "coco17" and pcp_head) else None
    pred_roots: dict[str, list[np.ndarray]] = {s: [] for s in stages}
    pred_boxes: dict[str, list[np.ndarray]] = {s: [] for s in stages}
    gt_roots, gt_boxes = [], []
    frames, seconds = 0, 0.0
    refine_seconds = {s: 0.0 for s in stages}
    matched = {s: 0 for s in stages}
    predicted = {s: 0 for s in stages}
    try:
        for chunk in samples:
            hm = torch.from_numpy(np.stack([s["heatmaps"] for s in chunk]))
            # the refinement reads the 2D people where a sample has them, as infer --keypoints does
            evidences: list[Evidence] = [
                KeypointEvidence(np.asarray(s["keypoint_pixels"]), np.asarray(s["keypoint_scores"]))
                if "keypoint_pixels" in s else
                HeatmapEvidence(np.asarray(s["heatmaps"]), cfg.heatmap_geometry, heatmap_peak_offset) for s in chunk]
            # every proposal stays (the network-only stage is all of them), but the gate's recovered
            # proposals join them for the refinement's stages, as they do in infer
            t0 = time.perf_counter()
            out = model(hm, rig) if refiner is None else \
                model(hm, rig, proposal_gates=[refiner.proposal_gate(e, gating=False) for e in evidences])
            seconds += time.perf_counter() - t0
            for b, s in enumerate(chunk):
                n = int(s["num_people"])
                gt = np.asarray(s["poses"], np.float64)[:n]
                vis = np.asarray(s["visibility"], np.float64)[:n]
                valid = out.valid[b].cpu().numpy()
                network = ~out.recovered[b].cpu().numpy()[valid]  # the detector's own proposals
                poses = out.poses[b].cpu().numpy()[valid]
                score = getattr(out, rank_by)[b].cpu().numpy()[valid]
                roots = out.roots[b].cpu().numpy()[valid]
                boxes = out.boxes[b].cpu().numpy()[valid]
                gt14 = coco17_to_shelf14(gt, head=pcp_head)[0] if pcps is not None and pcp_head is not None else None
                evidence = evidences[b]
                for stage in stages:
                    t1 = time.perf_counter()
                    if stage == "none" or refiner is None:
                        keep = np.flatnonzero(network)
                        p, sc = poses[keep], score[keep]
                    else:
                        # the gate on the network's roots: as if it ran before the joint network
                        # (each proposal's joints are its own, so the poses that pass are the same)
                        r = refiner(poses, score, evidence, stage, roots=roots)
                        p, sc, keep = r.poses, r.scores, r.index
                    refine_seconds[stage] += time.perf_counter() - t1
                    matched[stage] += pose_matches(p, sc, gt)
                    predicted[stage] += len(p)
                    aps[stage].add_frame(p, sc, gt, vis)
                    if pcps is not None and gt14 is not None:
                        pcps[stage].add_frame(p, gt14, [0] * n)
                    pred_roots[stage].append(roots[keep])
                    pred_boxes[stage].append(boxes[keep])
                gt_t = torch.as_tensor(gt, dtype=torch.float32)
                groots = pose_root(gt_t, cfg.root_joints)
                gboxes = box_targets(gt_t, groots, torch.as_tensor(vis, dtype=torch.float32), cfg.box_margin_mm,
                                     cfg.cube_size_mm, cfg.visibility_threshold) * cfg.cube_size_mm
                gt_roots.append(groots.numpy())
                gt_boxes.append(gboxes.numpy())
                frames += 1
    finally:
        model.train(was_training)
    results: dict[str, dict[str, float]] = {}
    for stage in stages:
        result = aps[stage].compute()
        if pcps is not None:
            result["pcp3d"] = float(pcps[stage].compute()["average"])  # type: ignore[arg-type]
        det = detection_metrics(pred_roots[stage], gt_roots, pred_boxes[stage], gt_boxes)
        result.update({f"hdn_{k}": v for k, v in det.items()})
        result["model_ms_per_frame"] = 1000.0 * seconds / max(frames, 1)
        result["refine_ms_per_frame"] = 1000.0 * refine_seconds[stage] / max(frames, 1)
        result["precision@500"] = matched[stage] / predicted[stage] if predicted[stage] else 0.0
        results[stage] = result
    return results


@torch.no_grad()
def evaluate_shelf_campus(model: FasterVoxelPose, dataset: Any, source: str = "detections",
                          batch_size: int = 4) -> dict[str, Any]:
    """PCP3D on a :class:`fastervoxelpose.datasets.ShelfCampus` (docs/METHOD.md §12.2): heatmaps from the 2D
    detections (``source="detections"``) or the projected ground truth (``"ground_truth"``, a
    COCO-17 model then needs COCO-17 ground truth, which Shelf/Campus lack: not supported)."""
    if source != "detections":
        raise ValueError(f"source: Shelf/Campus ground truth is Shelf-14; expected 'detections', got {source!r}")
    if model.config.skeleton != "coco17":
        raise ValueError(f"model: Shelf/Campus evaluation needs a COCO-17 model, got {model.config.skeleton!r}")
    model.eval()
    head = "shelf" if dataset.dataset == "shelf" else "campus"
    pcp = PCP3D(num_actors=dataset.poses_mm.shape[0], head=head,
                average_actors=tuple(range(min(3, dataset.poses_mm.shape[0]))))
    frames = list(dataset)
    for i in range(0, len(frames), batch_size):
        chunk = frames[i:i + batch_size]
        hm = np.stack([dataset.heatmaps_from_detections(f) for f in chunk])
        out = model(torch.from_numpy(hm), dataset.rig)
        for b, f in enumerate(chunk):
            valid = out.valid[b].cpu().numpy()
            pcp.add_frame(out.poses[b].cpu().numpy()[valid], f.poses_mm, f.person_ids)
    return pcp.compute()


def finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float (inf, nan) replaced by None, for strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


def format_table(rows: dict[str, dict[str, Any]], keys: list[str]) -> str:
    """A plain-text table: one row per entry of ``rows``, one column per key."""
    head = ["model"] + keys
    body = []
    for name, metrics in rows.items():
        cells = [name]
        for k in keys:
            v = metrics.get(k, "")
            if isinstance(v, float):
                pct = k.startswith(("ap@", "recall", "precision", "pcp", "mean_ap", "hdn_precision", "hdn_recall", "hdn_box_iou"))
                cells.append("inf" if math.isinf(v) else f"{100 * v:.2f}" if pct else f"{v:.2f}")
            else:
                cells.append(str(v))
        body.append(cells)
    widths = [max(len(r[i]) for r in [head] + body) for i in range(len(head))]
    line = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths))  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(r) for r in body])


TABLE_KEYS = ["pcp3d", "ap@25", "ap@50", "ap@100", "ap@150", "mpjpe@500", "recall@500", "precision@500",
              "hdn_root_error", "hdn_precision", "hdn_recall", "hdn_box_iou", "frames"]


