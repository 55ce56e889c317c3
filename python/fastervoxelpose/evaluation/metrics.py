"""Evaluation metrics with the published protocols (docs/METHOD.md §12).

* :class:`PanopticAP`: CMU Panoptic AP@25..150 mm, Recall@t, MPJPE@500 mm and Recall@500 mm with
  the reference's matching (docs/METHOD.md §12.1): every prediction is matched to the ground-truth person of
  least MPJPE (joints with visibility > 0.1, no root alignment), records are ranked by score, a
  record is a true positive when its MPJPE is under the threshold and its ground truth is not
  taken yet; AP is the VOC all-points area under the monotone precision.
* :class:`PCP3D`: Shelf/Campus PCP3D per actor, per part and per part group, and the average
  over actors 1-3 (docs/METHOD.md §12.2). COCO-17 predictions are converted to Shelf-14 with the head
  correction (:func:`fastervoxelpose.core.skeletons.coco17_to_shelf14`). Unlike either reference code,
  a frame with no prediction counts each of its actors' parts as wrong: it is never skipped and
  never crashes.
* :func:`detection_metrics`: the detection network (HDN) alone, which neither reference code
  evaluates (docs/METHOD.md §12.3): root error, precision and recall at 500 mm and ground-plane box IoU of the
  matched pairs.

All distances are in mm; poses are ``(J, 3)`` world coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..core.skeletons import coco17_to_shelf14

__all__ = ["PANOPTIC_THRESHOLDS", "PanopticAP", "average_precision", "mpjpe_matrix", "PCP3D", "PCP_PARTS",
           "PCP_GROUPS", "part_correct", "detection_metrics", "ground_box_iou", "match_by_distance"]

#: The AP thresholds of the Panoptic protocol, mm.
PANOPTIC_THRESHOLDS: tuple[int, ...] = (25, 50, 75, 100, 125, 150)


def _poses(value: np.ndarray | Sequence, name: str, joints: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, joints or 0, 3)
    if arr.ndim != 3 or arr.shape[-1] != 3 or (joints is not None and arr.shape[1] != joints):
        want = f"(N, {joints if joints is not None else 'J'}, 3)"
        raise ValueError(f"{name}: expected {want} poses, got shape {arr.shape}")
    return arr


def mpjpe_matrix(predictions: np.ndarray, truth: np.ndarray, visibility: np.ndarray | None = None,
                 threshold: float = 0.1) -> np.ndarray:
    """``(K, G)`` mean per-joint position error of each prediction against each ground truth,
    over the ground truth's joints with visibility > ``threshold`` (all when None). A ground
    truth with no visible joint gives ``inf``."""
    pred = _poses(predictions, "predictions")
    gt = _poses(truth, "truth", pred.shape[1] if len(pred) else None)
    if len(pred) == 0 or len(gt) == 0:
        return np.zeros((len(pred), len(gt)))
    vis = np.ones(gt.shape[:2], bool) if visibility is None else np.asarray(visibility) > threshold
    if vis.shape != gt.shape[:2]:
        raise ValueError(f"visibility: expected {gt.shape[:2]}, got {vis.shape}")
    dist = np.linalg.norm(pred[:, None] - gt[None], axis=-1)  # (K, G, J)
    count = vis.sum(-1)  # (G,)
    total = np.where(vis[None], dist, 0.0).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count[None] > 0, total / np.maximum(count[None], 1), np.inf)


def average_precision(errors: np.ndarray, gt_ids: np.ndarray, scores: np.ndarray, total_gt: int,
                      threshold: float) -> tuple[float, float]:
    """The reference's AP and final recall at ``threshold`` mm over records ``(error, gt_id,
    score)`` (one per prediction): see the module docstring. Returns ``(ap, recall)``."""
    errors, gt_ids, scores = np.asarray(errors, float), np.asarray(gt_ids), np.asarray(scores, float)
    order = np.argsort(-scores, kind="stable")
    taken: set[int] = set()
    tp = np.zeros(len(order))
    for rank, i in enumerate(order):
        if errors[i] < threshold and int(gt_ids[i]) not in taken:
            tp[rank] = 1.0
            taken.add(int(gt_ids[i]))
    fp = 1.0 - tp
    ctp, cfp = np.cumsum(tp), np.cumsum(fp)
    recall = ctp / (total_gt + 1e-5)
    precision = ctp / (ctp + cfp + 1e-5)
    for n in range(len(precision) - 2, -1, -1):
        precision[n] = max(precision[n], precision[n + 1])
    precision = np.concatenate([[0.0], precision, [0.0]])
    recall = np.concatenate([[0.0], recall, [1.0]])
    index = np.flatnonzero(recall[1:] != recall[:-1])
    ap = float(np.sum((recall[index + 1] - recall[index]) * precision[index + 1]))
    return ap, float(recall[-2])


@dataclass
class PanopticAP:
    """Accumulates frames, then :meth:`compute` gives the Panoptic metrics.

    Args:
        thresholds: the AP thresholds (mm).
        visibility_threshold: ground-truth joints with visibility above it count (0.1).
        mpjpe_threshold: the MPJPE / recall cut (500 mm).
    """

    thresholds: tuple[int, ...] = PANOPTIC_THRESHOLDS
    visibility_threshold: float = 0.1
    mpjpe_threshold: float = 500.0
    _errors: list[float] = field(default_factory=list, repr=False)
    _gt_ids: list[int] = field(default_factory=list, repr=False)
    _scores: list[float] = field(default_factory=list, repr=False)
    total_gt: int = 0
    frames: int = 0

    def add_frame(self, predictions: np.ndarray, scores: np.ndarray, truth: np.ndarray,
                  visibility: np.ndarray | None = None) -> None:
        """One frame: ``predictions`` ``(K, J, 3)`` (the valid ones only, flag >= 0),
        ``scores`` ``(K,)``, ``truth`` ``(G, J, 3)`` and its ``visibility`` ``(G, J)``. Every
        ground-truth person counts in the recall denominator, whatever the predictions."""
        pred = _poses(predictions, "predictions")
        gt = _poses(truth, "truth")
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(scores) != len(pred):
            raise ValueError(f"scores: expected {len(pred)} scores (one per prediction), got {len(scores)}")
        if len(pred) and len(gt) and pred.shape[1] != gt.shape[1]:
            raise ValueError(f"predictions: {pred.shape[1]} joints, but truth has {gt.shape[1]}")
        err = mpjpe_matrix(pred, gt, visibility, self.visibility_threshold)
        for k in range(len(pred)):
            if len(gt):
                g = int(np.argmin(err[k]))
                self._errors.append(float(err[k, g]))
                self._gt_ids.append(self.total_gt + g)
            else:  # nothing to match: a false positive at every threshold
                self._errors.append(math.inf)
                self._gt_ids.append(-1 - len(self._errors))
            self._scores.append(float(scores[k]))
        self.total_gt += len(gt)
        self.frames += 1

    def compute(self) -> dict[str, float]:
        """``{"ap@25", ..., "ap@150", "recall@25", ..., "mean_ap", "mpjpe@500", "recall@500",
        "frames", "ground_truth", "predictions"}``; mpjpe@500 is ``inf`` with no match (as the
        reference)."""
        errors, ids, scores = np.asarray(self._errors), np.asarray(self._gt_ids, dtype=np.int64), np.asarray(self._scores)
        out: dict[str, float] = {}
        aps = []
        for t in self.thresholds:
            ap, rec = average_precision(errors, ids, scores, self.total_gt, float(t))
            out[f"ap@{t}"] = ap
            out[f"recall@{t}"] = rec
            aps.append(ap)
        out["mean_ap"] = float(np.mean(aps))
        order = np.argsort(-scores, kind="stable")
        used: set[int] = set()
        matched = []
        for i in order:
            if errors[i] < self.mpjpe_threshold and int(ids[i]) not in used:
                matched.append(errors[i])
                used.add(int(ids[i]))
        out["mpjpe@500"] = float(np.mean(matched)) if matched else math.inf
        close = {int(g) for e, g in zip(errors, ids) if e < self.mpjpe_threshold}
        out["recall@500"] = len(close) / (self.total_gt + 1e-5) if self.total_gt else 0.0
        out.update(frames=float(self.frames), ground_truth=float(self.total_gt), predictions=float(len(errors)))
        return out


# --- Shelf / Campus PCP3D -------------------------------------------------------------------
#: The 10 parts of Shelf-14: 9 limbs and the torso (hip midpoint -> bottom head, index -1 below).
PCP_PARTS: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (3, 4), (4, 5), (6, 7), (7, 8), (9, 10), (10, 11),
                                          (12, 13), (-1, 12))
#: Part groups as VoxelPose prints them (indices into :data:`PCP_PARTS`).
PCP_GROUPS: dict[str, tuple[int, ...]] = {"head": (8,), "torso": (9,), "upper_arms": (5, 6), "lower_arms": (4, 7),
                                          "upper_legs": (1, 2), "lower_legs": (0, 3)}


def _part_ends(pose: np.ndarray, part: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    a, b = part
    start = (pose[2] + pose[3]) / 2 if a == -1 else pose[a]
    return start, pose[b]


def part_correct(pred: np.ndarray, truth: np.ndarray, part: tuple[int, int], alpha: float = 0.5) -> bool:
    """The PCP rule: the mean end-point error is at most ``alpha`` x the true part length."""
    ps, pe = _part_ends(pred, part)
    gs, ge = _part_ends(truth, part)
    err = (np.linalg.norm(ps - gs) + np.linalg.norm(pe - ge)) / 2.0
    return bool(err <= alpha * np.linalg.norm(ge - gs))


@dataclass
class PCP3D:
    """Accumulates Shelf/Campus frames, then :meth:`compute` gives PCP3D.

    Args:
        num_actors: actors of the ground truth (Shelf 4, Campus 3).
        head: the COCO-17 -> Shelf-14 head rule, ``"shelf"`` (with the nose correction) or
            ``"campus"`` (docs/METHOD.md §8, §12.2).
        pred_skeleton: ``"coco17"`` (converted) or ``"shelf14"`` (used as is).
        average_actors: the actors of the reported average (the reference: actors 1-3).
        alpha: the PCP threshold factor (0.5).
        recall_threshold: a match counts in ``recall`` when its 14-joint MPJPE is below (500).
    """

    num_actors: int
    head: str = "shelf"
    pred_skeleton: str = "coco17"
    average_actors: tuple[int, ...] = (0, 1, 2)
    alpha: float = 0.5
    recall_threshold: float = 500.0
    _correct: np.ndarray = field(init=False, repr=False)
    _frames: np.ndarray = field(init=False, repr=False)
    _recalled: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.num_actors < 1:
            raise ValueError(f"num_actors: expected >= 1, got {self.num_actors}")
        if self.head not in ("shelf", "campus"):
            raise ValueError(f"head: expected 'shelf' or 'campus', got {self.head!r}")
        if self.pred_skeleton not in ("coco17", "shelf14"):
            raise ValueError(f"pred_skeleton: expected 'coco17' or 'shelf14', got {self.pred_skeleton!r}")
        bad = [a for a in self.average_actors if not 0 <= a < self.num_actors]
        if bad:
            raise ValueError(f"average_actors: {bad} outside 0..{self.num_actors - 1}")
        self._correct = np.zeros((self.num_actors, len(PCP_PARTS)))
        self._frames = np.zeros(self.num_actors)
        self._recalled = np.zeros(self.num_actors)

    def add_frame(self, predictions: np.ndarray, truth: np.ndarray, actors: Sequence[int] | None = None) -> None:
        """One frame: ``predictions`` ``(K, 17 or 14, 3)`` (valid ones only; K may be 0),
        ``truth`` ``(G, 14, 3)`` Shelf-14 of the actors present, ``actors`` ``(G,)`` their
        actor indices (default ``0..G-1``)."""
        joints = 17 if self.pred_skeleton == "coco17" else 14
        pred = _poses(predictions, "predictions", joints)
        gt = _poses(truth, "truth", 14)
        actors = list(range(len(gt))) if actors is None else [int(a) for a in actors]
        if len(actors) != len(gt):
            raise ValueError(f"actors: expected {len(gt)} actor indices, got {len(actors)}")
        bad = [a for a in actors if not 0 <= a < self.num_actors]
        if bad:
            raise ValueError(f"actors: {bad} outside 0..{self.num_actors - 1}")
        if len(pred) and self.pred_skeleton == "coco17":
            pred, _ = coco17_to_shelf14(pred, head=self.head)
        pred = np.nan_to_num(pred, nan=1e9)  # an unconvertible joint can never be right
        for g, actor in enumerate(actors):
            self._frames[actor] += 1
            if len(pred) == 0:
                continue  # every part of this actor is a miss
            err = np.linalg.norm(pred - gt[g][None], axis=-1).mean(-1)
            best = int(np.argmin(err))
            if err[best] < self.recall_threshold:
                self._recalled[actor] += 1
            for p, part in enumerate(PCP_PARTS):
                self._correct[actor, p] += part_correct(pred[best], gt[g], part, self.alpha)

    def compute(self) -> dict[str, object]:
        """``{"pcp_per_actor": [A], "pcp_per_part": [A][10], "groups": {name: value over the
        averaged actors}, "average": mean PCP over ``average_actors``, "recall@500", "frames"}``;
        percentages are fractions in [0, 1]."""
        per_part = self._correct / np.maximum(self._frames, 1)[:, None]
        per_actor = per_part.mean(-1)
        seen = [a for a in self.average_actors if self._frames[a] > 0]
        avg = float(np.mean(per_actor[seen])) if seen else 0.0
        groups = {name: float(np.mean(per_part[seen][:, list(idx)])) if seen else 0.0
                  for name, idx in PCP_GROUPS.items()}
        total = self._frames.sum()
        return {"pcp_per_actor": per_actor.tolist(), "pcp_per_part": per_part.tolist(), "groups": groups,
                "average": avg, "recall@500": float(self._recalled.sum() / total) if total else 0.0,
                "frames": self._frames.tolist()}


# --- HDN detection ----------------------------------------------------------------------------
def ground_box_iou(centre_a: np.ndarray, size_a: np.ndarray, centre_b: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """IoU of axis-aligned ground-plane boxes given by x-y centres ``(..., 2)`` and widths
    ``(..., 2)`` (x, y) in mm."""
    ca, sa = np.asarray(centre_a, float)[..., :2], np.abs(np.asarray(size_a, float))
    cb, sb = np.asarray(centre_b, float)[..., :2], np.abs(np.asarray(size_b, float))
    lo = np.maximum(ca - sa / 2, cb - sb / 2)
    hi = np.minimum(ca + sa / 2, cb + sb / 2)
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    union = np.prod(sa, -1) + np.prod(sb, -1) - inter
    return inter / np.maximum(union, 1e-9)


def match_by_distance(pred: np.ndarray, truth: np.ndarray, threshold: float) -> list[tuple[int, int, float]]:
    """Greedy one-to-one matching of points ``(K, D)`` and ``(G, D)``: the closest remaining pair
    first, while its distance is below ``threshold``. ``[(k, g, distance)]``."""
    pred, truth = np.asarray(pred, float), np.asarray(truth, float)
    if len(pred) == 0 or len(truth) == 0:
        return []
    dist = np.linalg.norm(pred[:, None] - truth[None], axis=-1)
    pairs = []
    flat = np.argsort(dist, axis=None, kind="stable")
    used_k, used_g = set(), set()
    for f in flat:
        k, g = divmod(int(f), dist.shape[1])
        if dist[k, g] >= threshold:
            break
        if k in used_k or g in used_g:
            continue
        used_k.add(k); used_g.add(g)
        pairs.append((k, g, float(dist[k, g])))
    return pairs


def detection_metrics(pred_roots: Sequence[np.ndarray], gt_roots: Sequence[np.ndarray],
                      pred_boxes: Sequence[np.ndarray] | None = None, gt_boxes: Sequence[np.ndarray] | None = None,
                      threshold: float = 500.0) -> dict[str, float]:
    """HDN metrics over frames: per frame, predicted roots ``(K, 3)`` (valid ones) and true roots
    ``(G, 3)`` are matched one-to-one, closest first, within ``threshold`` mm (3D).

    Returns ``{"root_error": mean 3D distance of the matches (mm, nan with none),
    "root_error_xy", "precision": matches / predictions, "recall": matches / ground truth,
    "box_iou": mean ground-plane IoU of the matched boxes (with ``pred_boxes`` / ``gt_boxes``,
    ``(K, 2)`` / ``(G, 2)`` widths in mm), "matches", "predictions", "ground_truth"}``. A frame
    with no prediction adds its people to the recall denominator."""
    if len(pred_roots) != len(gt_roots):
        raise ValueError(f"pred_roots: {len(pred_roots)} frames, gt_roots has {len(gt_roots)}")
    with_boxes = pred_boxes is not None and gt_boxes is not None
    errors, errors_xy, ious = [], [], []
    n_pred = n_gt = 0
    for f, (p, g) in enumerate(zip(pred_roots, gt_roots)):
        p = np.asarray(p, float).reshape(-1, 3)
        g = np.asarray(g, float).reshape(-1, 3)
        n_pred += len(p); n_gt += len(g)
        for k, j, d in match_by_distance(p, g, threshold):
            errors.append(d)
            errors_xy.append(float(np.linalg.norm(p[k, :2] - g[j, :2])))
            if with_boxes:
                pb = np.asarray(pred_boxes[f], float).reshape(-1, 2)  # type: ignore[index]
                gb = np.asarray(gt_boxes[f], float).reshape(-1, 2)  # type: ignore[index]
                ious.append(float(ground_box_iou(p[k], pb[k], g[j], gb[j])))
    m = len(errors)
    return {"root_error": float(np.mean(errors)) if m else math.nan,
            "root_error_xy": float(np.mean(errors_xy)) if m else math.nan,
            "precision": m / n_pred if n_pred else 0.0, "recall": m / n_gt if n_gt else 0.0,
            "box_iou": float(np.mean(ious)) if ious else math.nan,
            "matches": float(m), "predictions": float(n_pred), "ground_truth": float(n_gt)}
