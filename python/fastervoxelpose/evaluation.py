"""Evaluation of a model on held-out synthetic scenes, Panoptic, Shelf/Campus and detection inputs.

:func:`evaluate_samples` runs a model over samples ``{"heatmaps", "poses", "visibility",
"num_people"}`` (the training datasets' layout) and returns the metrics of
:mod:`fastervoxelpose.metrics`: Panoptic AP / recall / MPJPE@500 for any skeleton, PCP3D for
COCO-17 models (the ground truth goes through the same COCO-17 -> Shelf-14 conversion as the
prediction, every person counted as one actor), and the detection (HDN) metrics.
:func:`evaluate_shelf_campus` follows §12.2 on the real Shelf/Campus ground truth with
heatmaps from the 2D detection pickle. ``fastervoxelpose eval`` (:func:`run`) prints a table and
writes JSON.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Iterator, Sequence

import numpy as np
import torch

from .cameras import CameraRig
from .metrics import PCP3D, PanopticAP, detection_metrics
from .models import FasterVoxelPose
from .models.training import box_targets, root_positions
from .refine import REFINE_MODES, HeatmapEvidence, Refiner, check_mode
from .skeletons import coco17_to_shelf14

if TYPE_CHECKING:  # imported lazily at run time: the training package imports this module
    from .training.config import TrainingConfig
    from .training.data import SceneDataset

__all__ = ["evaluate_samples", "evaluate_stages", "pose_matches", "evaluate_shelf_campus", "heldout_scenes", "batches",
           "format_table", "finite_or_none", "add_arguments", "run"]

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
    ``"full"``) from one network run per batch: ``{stage: metrics}``."""
    for stage in stages:
        check_mode(stage, "refine")
    was_training = model.training
    model.eval()
    cfg = model.config
    refiner = Refiner(rig, cfg.skeleton) if any(s != "none" for s in stages) else None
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
            t0 = time.perf_counter()
            out = model(hm, rig)
            seconds += time.perf_counter() - t0
            for b, s in enumerate(chunk):
                n = int(s["num_people"])
                gt = np.asarray(s["poses"], np.float64)[:n]
                vis = np.asarray(s["visibility"], np.float64)[:n]
                valid = out.valid[b].cpu().numpy()
                poses = out.poses[b].cpu().numpy()[valid]
                score = getattr(out, rank_by)[b].cpu().numpy()[valid]
                roots = out.roots[b].cpu().numpy()[valid]
                boxes = out.boxes[b].cpu().numpy()[valid]
                gt14 = coco17_to_shelf14(gt, head=pcp_head)[0] if pcps is not None and pcp_head is not None else None
                evidence = HeatmapEvidence(np.asarray(s["heatmaps"]), cfg.heatmap_geometry, heatmap_peak_offset)
                for stage in stages:
                    t1 = time.perf_counter()
                    if stage == "none" or refiner is None:
                        p, sc, keep = poses, score, np.arange(len(poses))
                    else:
                        r = refiner(poses, score, evidence, stage)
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
                groots = root_positions(gt_t, cfg.root_joints)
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
    """PCP3D on a :class:`fastervoxelpose.datasets.ShelfCampus` (§12.2): heatmaps from the 2D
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


# --- command line ---------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, action="append",
                        help="a shipped model name (shelf, campus, panoptic) or a .safetensors checkpoint; repeatable")
    parser.add_argument("--data", default="synthetic", choices=["synthetic", "panoptic", "shelf", "campus"],
                        help="synthetic: held-out scenes; panoptic: a sequence folder; shelf/campus: actorsGT + detections")
    parser.add_argument("--config", help="training config whose data section defines the synthetic scenes "
                                         "(default: the model's shipped config)")
    parser.add_argument("--scenes", type=int, default=200, help="held-out synthetic scenes")
    parser.add_argument("--seed", type=int, default=2_000_003,
                        help="seed of the held-out scenes (training validation uses 1000003)")
    parser.add_argument("--clean", action="store_true", help="synthetic heatmaps without detector noise")
    parser.add_argument("--root", help="Panoptic sequence folder, or the Shelf/Campus folder")
    parser.add_argument("--actors-gt", help="Shelf/Campus actorsGT.mat")
    parser.add_argument("--calibration", help="Shelf/Campus calibration JSON")
    parser.add_argument("--predictions", help="Shelf/Campus 2D detection pickle")
    parser.add_argument("--min-score", type=float, help="override the model's detection threshold (min_score)")
    parser.add_argument("--adapt", action="store_true",
                        help="synthetic data: point each model at the config's capture space (regridded to the model's "
                             "voxel spacing) and heatmap geometry, e.g. the 'universal' model on any rig")
    parser.add_argument("--refine", default="full", choices=REFINE_MODES + ("all",),
                        help="synthetic/panoptic: the network's poses verified and refined with the heatmaps (full, "
                             "the default), verified only (verify), alone (none), or all three from one network run "
                             "(all: one row per stage)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    parser.add_argument("--json", dest="json_out",
                        help="write the metrics to this JSON file (inf/nan, e.g. MPJPE with no match, as null)")


def _load(name: str) -> tuple[FasterVoxelPose, dict[str, Any]]:
    from .checkpoints import load_checkpoint, read_checkpoint_metadata
    from .zoo import available_models, load_model

    if name in available_models():
        model = load_model(name)
        return model, read_checkpoint_metadata(getattr(model, "zoo_path"))
    path = Path(name)
    if not path.exists():
        raise FileNotFoundError(f"--model: {name} is neither a shipped model ({available_models()}) nor a file")
    return load_checkpoint(path), read_checkpoint_metadata(path)


def heldout_scenes(model: FasterVoxelPose, tcfg: TrainingConfig, scenes: int, seed: int, clean: bool = False,
                   adapt: bool = False) -> tuple[CameraRig, SceneDataset]:
    """The rig and the held-out synthetic scenes of training config ``tcfg`` for ``model``
    (``fastervoxelpose eval --data synthetic``): people from the held-out mocap trials, detector
    noise unless ``clean``; with ``adapt``, the model is first pointed at the config's capture
    space and heatmap geometry (:func:`fastervoxelpose.zoo.adapt_to`)."""
    from .training.config import build_model_config
    from .training.data import SceneDataset, load_pose_sources, resolve_rig
    from .zoo import adapt_to

    rig = resolve_rig(tcfg.data.rig, tcfg.data.rig_names)
    if adapt:
        target = build_model_config(tcfg.model)
        adapt_to(model, target.space, target.heatmap_geometry)
    sources = load_pose_sources(tcfg.data, model.config.skeleton)
    return rig, SceneDataset(sources.holdout or sources.train, rig, model.config, tcfg.data, seed, scenes,
                             noise=not clean)


def run(args: argparse.Namespace) -> int:
    from .training.config import config_from_dict, load_config

    if args.scenes < 1:
        raise ValueError(f"--scenes: expected a number of held-out scenes >= 1, got {args.scenes}")
    if args.batch_size < 1:
        raise ValueError(f"--batch-size: expected a whole number >= 1, got {args.batch_size}")
    if args.threads is not None and args.threads < 0:
        raise ValueError(f"--threads: expected a whole number >= 0 (0: torch's default), got {args.threads}")
    if args.threads:
        torch.set_num_threads(args.threads)
    results: dict[str, dict[str, Any]] = {}
    stages = REFINE_MODES if getattr(args, "refine", "full") == "all" else (getattr(args, "refine", "full"),)
    staged: dict[str, dict[str, Any]]
    for name in args.model:
        model, meta = _load(name)
        if args.min_score is not None:
            import dataclasses
            model.config = dataclasses.replace(model.config, min_score=args.min_score)
        t0 = time.perf_counter()
        if args.data == "synthetic":
            if args.config:
                tcfg = load_config(args.config)
            elif "training_config" in meta.get("extra", {}):
                tcfg = config_from_dict(meta["extra"]["training_config"], f"{name} (embedded config)")
            else:
                raise ValueError(f"--config: {name} carries no training config; pass --config")
            rig, ds = heldout_scenes(model, tcfg, args.scenes, args.seed, clean=args.clean,
                                     adapt=getattr(args, "adapt", False))
            head = "campus" if tcfg.model.preset == "campus" else "shelf"
            staged = evaluate_stages(model, rig, batches(ds, args.batch_size), stages, pcp_head=head)
        elif args.data == "panoptic":
            from .datasets import PanopticSequence
            if not args.root:
                raise ValueError("--root: the Panoptic sequence folder is needed for --data panoptic")
            seq = PanopticSequence(args.root, joints=model.config.num_joints)
            geo = [model.config.heatmap_geometry] * len(seq.rig)
            samples = ({"heatmaps": seq.heatmaps(f, geo), "poses": f.poses_mm, "visibility": f.visibility,
                        "num_people": len(f.poses_mm)} for f in seq)
            staged = evaluate_stages(model, seq.rig, batches(samples, args.batch_size), stages, pcp_head=None)
        else:
            from .datasets import ShelfCampus
            if not (args.actors_gt and args.calibration and args.predictions):
                raise ValueError("--actors-gt, --calibration and --predictions are needed for --data shelf/campus")
            real = ShelfCampus(args.actors_gt, args.calibration, args.data, args.predictions)
            if real.geometries()[0].heatmap_size != model.config.heatmap_geometry.heatmap_size:
                raise ValueError(f"--model: {name} expects heatmaps {model.config.heatmap_geometry.heatmap_size}, "
                                 f"{args.data} gives {real.geometries()[0].heatmap_size}")
            pcp = evaluate_shelf_campus(model, real, batch_size=args.batch_size)
            groups = {f"pcp_{k}": v for k, v in pcp["groups"].items()}  # type: ignore[union-attr]
            staged = {"none": {"pcp3d": pcp["average"], **groups,
                               "recall@500": pcp["recall@500"], "pcp_per_actor": pcp["pcp_per_actor"],
                               "frames": float(len(real))}}
        for stage, metrics in staged.items():
            results[name if len(staged) == 1 else f"{name} [{stage}]"] = {
                **metrics, "eval_seconds": time.perf_counter() - t0, "refine": stage}
    print(format_table(results, [k for k in TABLE_KEYS if any(k in m for m in results.values())]))
    if args.json_out:
        doc = {"data": args.data, "scenes": args.scenes, "seed": args.seed, "clean": bool(args.clean),
               "refine": getattr(args, "refine", "full"), "results": results}
        Path(args.json_out).write_text(json.dumps(finite_or_none(doc), indent=1, allow_nan=False))
    return 0
