"""The end-to-end model: multi-view heatmaps and a camera rig in, 3D poses out.

Pipeline of one frame (docs/METHOD.md §0, docs/api.md):

1. bird's-eye map (J, X, Y) of the view-averaged volume               [volume core]
2. :class:`BirdsEyeNet`: root heatmap, box size, sub-voxel offset     [CNN]
3. 3x3 NMS + top-K cells; the height column (J, Z) at each cell       [volume core]
4. :class:`HeightNet`: 1D root heatmap -> height (sub-bin refined)    [CNN]
5. per proposal, the box-masked cube's xy/xz/yz planes (3, J, N, N)   [volume core]
6. :class:`PlaneNet` (shared by the planes) -> soft-argmax per joint,
   :class:`WeightNet` confidences -> per-axis weighted fusion          [CNN]

Deviations from the reference code (each on purpose):

* The person cube is centred exactly on the proposal (the reference snaps it to a 31.7 mm grid).
* The output score is the detector's (2D peak x 1D peak), which also decides validity; the
  reference overwrites the output score with the joint network's mean softmax peak, returned
  here separately as ``joint_confidence`` (docs/METHOD.md §16).
* Non-maxima are -inf in the top-K (not 0), and the flat-index split is right for non-square
  grids; see :mod:`.proposals`.
* Target and loss deviations are listed in :mod:`.training`.
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Literal, Sequence

import numpy as np
import torch
from torch import nn

from ..core.cameras import CameraRig
from ..core.config import ModelConfig
from ..core.geometry import HeatmapGeometry
from ..core.proposal_gates import ProposalGate, apply_proposal_gates, recovered_proposals
from ..core.skeletons import pose_root
from ..core.space import Space
from ..volume import NoGradientWarning, PreparedHeatmaps, VolumeBuilder
from .losses import (LossConfig, PoseTargets, bev_target, box_targets, gather_cells, height_target, joint_losses, masked_l1,
                     match_proposals, plane_distillation, substitute_boxes)
from .networks import BirdsEyeNet, BirdsEyeOutput, HeightNet, PlaneNet, WeightNet
from .ops import PLANE_AXES, fuse_planes, soft_argmax_2d
from .proposals import height_from_heatmap, proposal_scores, proposal_xy, top_k_peaks

__all__ = ["FasterVoxelPose", "PoseOutput", "PreparedInput"]

logger = logging.getLogger(__name__)

Layout = Literal["auto", "channel_first", "channel_last"]
ResolvedLayout = Literal["channel_first", "channel_last"]
_MAX_CACHED_BUILDERS = 8


@dataclass
class PoseOutput:
    """What :meth:`FasterVoxelPose.forward` returns (B frames, K = ``max_people`` slots).

    Attributes:
        poses: ``(B, K, J, 3)`` fused joints, world mm; zero where ``valid`` is False, and
            everywhere in ``LossConfig.train_proposals="ground_truth"`` training (the joint network then
            runs on the ground-truth roots, for the losses only), and on the slots of people
            that ``targets.joint_mask`` leaves out.
        scores: ``(B, K)`` detector score, 2D peak x 1D peak (-inf for empty slots).
        valid: ``(B, K)`` the slot holds a person: score > ``min_score`` at inference; in
            training, the proposal matched a ground-truth person (the reference's flag).
        roots: ``(B, K, 3)`` proposal centres, world mm.
        boxes: ``(B, K, 2)`` box width (x) and depth (y), mm, as given to the joint network.
        plane_poses: ``(B, K, 3, J, 2)`` world-mm predictions on the xy, xz and yz planes.
        plane_weights: ``(B, K, 3, J)`` the fusion confidences.
        joint_confidence: ``(B, K)`` mean over planes and joints of the softmax peaks.
        bev_heatmap: ``(B, X, Y)`` raw root heatmap; height_heatmaps: ``(B, K, Z)``.
        matched: ``(B, K)`` ground-truth index of each slot, -1 for none (only with targets).
        losses: the weighted loss terms (only with targets); ``loss`` is their sum.
        recovered: ``(B, K)`` the slots whose root a proposal gate recovered from the 2D
            evidence (:mod:`fastervoxelpose.refine.recovery`) instead of the detector's peaks.
        person_planes: only with ``forward(..., keep_planes=True)``: ``(B, K, 3, J, N, N)`` the
            xy/xz/yz planes the joint network saw (:class:`~fastervoxelpose.volume.PersonPlanes`),
            zero on the slots it did not run on; ``cube_origins`` ``(B, K, 3)`` world mm of each
            cube's voxel (0, 0, 0), ``cube_spacing_mm`` its voxel spacing (None when no slot ran).
    """

    poses: torch.Tensor
    scores: torch.Tensor
    valid: torch.Tensor
    roots: torch.Tensor
    boxes: torch.Tensor
    plane_poses: torch.Tensor
    plane_weights: torch.Tensor
    joint_confidence: torch.Tensor
    bev_heatmap: torch.Tensor
    height_heatmaps: torch.Tensor
    matched: torch.Tensor | None = None
    losses: dict[str, torch.Tensor] = field(default_factory=dict)
    recovered: torch.Tensor | None = None
    person_planes: torch.Tensor | None = None
    cube_origins: torch.Tensor | None = None
    cube_spacing_mm: float | None = None

    @property
    def loss(self) -> torch.Tensor:
        if not self.losses:
            raise ValueError("loss: this output has no losses (call the model with targets)")
        return sum(self.losses.values())  # type: ignore[return-value]


@dataclass(frozen=True)
class PreparedInput:
    """One batch after :meth:`FasterVoxelPose.prepare`: each frame's heatmaps, checked and
    prepared once for the volume core (:meth:`VolumeBuilder.prepare`), their layout, the rig's
    volume builder, the bird's-eye maps ``(B, J, X, Y)``, and the model config and rig they were
    made for."""

    frames: list[PreparedHeatmaps]
    layout: ResolvedLayout
    builder: VolumeBuilder
    bev: torch.Tensor
    config: ModelConfig
    key: tuple


@dataclass
class _Joints:
    """Joint-network results for P proposals."""

    fused: torch.Tensor  # (P, J, 3)
    planes: torch.Tensor  # (P, 3, J, 2)
    weights: torch.Tensor  # (P, 3, J)
    confidence: torch.Tensor  # (P,)
    inputs: torch.Tensor  # (P, 3, J, N, N) the planes the network saw
    origins: torch.Tensor  # (P, 3) world mm of each cube's voxel (0, 0, 0)
    maps: torch.Tensor  # (3P, J, N, N) the plane network's heatmaps
    spacing_mm: float


class FasterVoxelPose(nn.Module):
    """Faster VoxelPose (ECCV 2022) as a PyTorch module.

    Args:
        config: a :class:`fastervoxelpose.core.config.ModelConfig`.

    Call it with heatmaps ``(B, V, J, H, W)`` (or channel-last ``(B, V, H, W, J)``; numpy or
    torch) and the :class:`CameraRig` of the V views; see :meth:`forward`. The volume core's
    sampling tables are cached per rig (static cameras cost nothing after the first frame).
    The volume back-projection is not differentiable w.r.t. the heatmaps: heatmaps are inputs.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        if not isinstance(config, ModelConfig):
            raise ValueError(f"config: expected a ModelConfig, got {type(config).__name__}")
        self.config = config
        joints = config.num_joints
        self.birds_eye = BirdsEyeNet(config.detector_channels, offset_head=config.offset_head,
                                     width=config.detector_width)
        self.height = HeightNet(joints)
        self.plane_net = PlaneNet(joints, width=config.joint_width)
        self.weight_net = WeightNet(config.weight_width, 2 * config.weight_width)
        self._builders: OrderedDict[tuple, VolumeBuilder] = OrderedDict()
        self._bf16 = False
        self._warned_no_gradient = False

    def __getstate__(self) -> dict[str, Any]:
        """Pickling and ``copy.deepcopy`` leave the per-rig volume builders behind (they hold
        Rust objects and are rebuilt on the next call)."""
        state = self.__dict__.copy()
        state["_builders"] = OrderedDict()
        return state

    # --- public -----------------------------------------------------------------------------
    def adapt(self, space: Space | None = None, geometry: HeatmapGeometry | None = None,
              min_score: float | None = None, regrid: bool = False) -> "FasterVoxelPose":
        """Points the model at another capture space / heatmap geometry / score threshold, the
        weights unchanged (:meth:`ModelConfig.adapted <fastervoxelpose.core.config.ModelConfig.adapted>`:
        the arguments, and the errors).

        Returns:
            ``self``.
        """
        self.config = self.config.adapted(space, geometry, min_score, regrid)
        if space is not None or geometry is not None:
            self.clear_builders()
        return self

    def clear_builders(self) -> None:
        """Drops the cached per-rig volume builders: their sampling tables belong to the space and
        geometry they were built for, and the cache is keyed by rig only."""
        self._builders.clear()

    def optimize_for_inference(self, bf16: bool = True) -> "FasterVoxelPose":
        """Eval mode, channels-last weights and (with ``bf16``) bfloat16 autocast around the CNNs.

        Only the bird's-eye and plane networks run in bf16; the height and weight networks, the
        soft-argmax, the fusion and all geometry stay in float32. On this project's AMX CPU the
        Panoptic-size model (80x80x20 space, 64^3 cubes, 15 joints) ran 2.0x (1 person) to 2.4x
        (5 people) faster on one thread. Training mode (``model.train()``) always runs in fp32.
        Returns ``self``."""
        self.eval()
        self.to(memory_format=torch.channels_last)
        self._bf16 = bool(bf16)
        return self

    def forward(self, heatmaps: Any, rig: CameraRig, targets: PoseTargets | None = None, *,
                layout: Layout = "auto", proposal_gates: Sequence[ProposalGate | None] | None = None,
                loss_config: LossConfig | None = None, keep_planes: bool = False,
                teacher: nn.Module | None = None) -> PoseOutput:
        """Estimates the 3D poses of a batch of frames seen by ``rig``.

        Args:
            heatmaps: ``(B, V, J, H, W)`` or ``(B, V, H, W, J)`` float heatmaps in [0, 1], numpy
                or torch, on any device (moved to the model's device as needed); or a
                :class:`PreparedInput` from :meth:`prepare` for this rig.
            rig: the V cameras, in the order of the view axis, shared by the batch.
            targets: ground truth; given, the model runs its training path: proposals are
                matched to ground truth, the joint network runs on the matched proposals (with
                the ground-truth box substitution) and ``losses`` are filled.
            loss_config: with ``targets``: the losses' targets, matching and weights
                (:class:`~fastervoxelpose.models.losses.LossConfig`; None: its defaults, the
                reference's). The training side owns it (``Trainer`` passes the training
                config's ``loss`` section), so that the model's config stays what inference needs.
            teacher: with ``targets``: a teacher's plane network (the ``plane_net`` of a model
                with the same joints and cube); the ``distill`` loss then pulls this model's plane
                heatmaps towards the teacher's on the same planes
                (:func:`~fastervoxelpose.models.losses.plane_distillation`, weight
                ``loss_weights.distill``).
            keep_planes: also return the person planes the joint network saw
                (``PoseOutput.person_planes``, for pictures); off, the output does not hold them.
            layout: ``"auto"``, ``"channel_first"`` or ``"channel_last"``.
            proposal_gates: inference only: per frame of the batch, None or a callable that
                takes the roots ``(K, 3)`` (world mm, float64 numpy) of the frame's valid
                proposals and returns ``(K,)`` bool, the ones the joint network runs on; the
                others leave ``valid`` (e.g. :meth:`fastervoxelpose.refine.Refiner.proposal_gate`). A
                :class:`~fastervoxelpose.core.proposal_gates.RecoveringGate` also puts the roots
                it recovers into the frame's free slots (``recovered``), with the bird's-eye
                maps' box and score at their cells.

        Returns:
            a :class:`PoseOutput`.

        Raises:
            ValueError: bad heatmaps, rig or gates (see :meth:`prepare`), or a loss configuration
                without targets.
        """
        cfg = self.config
        if loss_config is not None and targets is None:
            raise ValueError("loss_config: given without targets (it configures the training losses only)")
        if teacher is not None and targets is None:
            raise ValueError("teacher: given without targets (it teaches the training losses only)")
        if loss_config is not None and not isinstance(loss_config, LossConfig):
            raise ValueError(f"loss_config: expected a LossConfig, got {type(loss_config).__name__}")
        loss = loss_config if loss_config is not None else LossConfig()
        device = self._device()
        if isinstance(heatmaps, PreparedInput):
            if not isinstance(rig, CameraRig):
                raise ValueError(f"rig: expected a CameraRig, got {type(rig).__name__}")
            prepared = heatmaps
            if prepared.config is not self.config or prepared.key != self._prepare_key(rig, device):
                raise ValueError("heatmaps: this PreparedInput was made for another rig, device or model config; "
                                 "call prepare() again")
        else:
            prepared = self.prepare(heatmaps, rig, layout=layout)
        builder, resolved, frames = prepared.builder, prepared.layout, prepared.frames
        batch, k = len(frames), cfg.max_people
        if targets is not None:
            targets = targets.checked(batch, cfg.num_joints, device)

        # HDN: bird's-eye detection, height, proposals.
        det = self._run(self.birds_eye, self.detector_input(prepared.bev.to(device), builder))
        peaks = top_k_peaks(det.heatmap.detach().float(), k)
        columns = torch.stack([builder.columns(frames[b], peaks.cells[b].cpu(), layout=resolved)
                               for b in range(batch)]).to(device)  # (B, K, J, Z)
        height_maps = self._run(self.height, columns.flatten(0, 1)).float().reshape(batch, k, -1)
        z_bin, z_peak = height_from_heatmap(height_maps.detach().flatten(0, 1), cfg.height_refinement)
        offset_map = None if det.offset is None else det.offset.detach().float()
        xy_bin = proposal_xy(det.heatmap.detach().float(), peaks.cells, offset_map, cfg.root_refinement)
        roots = self._index_to_world(torch.cat([xy_bin, z_bin.reshape(batch, k, 1)], dim=-1))
        scores = proposal_scores(peaks.values, peaks.is_peak, z_peak.reshape(batch, k))
        boxes = gather_cells(det.size.detach().float(), peaks.cells).clamp(min=0.0)  # / cube size
        valid = peaks.is_peak & (scores > cfg.min_score)
        recovered = torch.zeros_like(valid)
        if proposal_gates is not None:
            if targets is not None:
                raise ValueError("proposal_gates: inference only (the training path runs on the matched proposals)")
            roots_np = roots.detach().cpu().double().numpy()
            gated = apply_proposal_gates(proposal_gates, roots_np, valid.cpu().numpy())
            roots_np, gated, cells_np, recovered_np = recovered_proposals(
                proposal_gates, roots_np, gated, peaks.cells.cpu().numpy(), cfg.space.origin_mm, cfg.space.spacing_mm,
                cfg.space.voxels)
            valid = torch.as_tensor(gated, device=valid.device)
            recovered = torch.as_tensor(recovered_np, device=valid.device)
            if recovered_np.any():  # the detector's own maps at the recovered roots
                more = recovered.shape[1] - k  # slots added for recovered roots without a free one
                cells = torch.as_tensor(cells_np, device=peaks.cells.device)
                roots = torch.as_tensor(roots_np, dtype=roots.dtype, device=roots.device)
                boxes = torch.where(recovered[..., None], gather_cells(det.size.detach().float(), cells).clamp(min=0.0),
                                    torch.cat([boxes, boxes.new_zeros((batch, more, 2))], dim=1))
                scores = torch.where(recovered, gather_cells(det.heatmap.detach().float()[:, None], cells)[..., 0],
                                     torch.cat([scores, scores.new_full((batch, more), -torch.inf)], dim=1))
                height_maps = torch.cat([height_maps, height_maps.new_zeros((batch, more, height_maps.shape[-1]))],
                                        dim=1)
                k += more

        matched = None
        losses: dict[str, torch.Tensor] = {}
        if targets is not None:
            gt_roots = pose_root(targets.poses, cfg.root_joints)
            gt_boxes = box_targets(targets.poses, gt_roots, targets.weights, cfg.box_margin_mm,
                                   cfg.cube_size_mm, cfg.visibility_threshold)
            matched = match_proposals(roots, peaks.is_peak, gt_roots, targets.mask, loss.match_radius_mm)
            valid = matched >= 0
            safe = matched.clamp(min=0)
            truth_boxes = torch.gather(gt_boxes, 1, safe[..., None].expand(-1, -1, 2))
            if valid.any():
                boxes = torch.where(valid[..., None], substitute_boxes(boxes, truth_boxes, loss.box_tolerance), boxes)
            losses.update(self._detection_losses(loss, det, height_maps, matched, gt_roots, gt_boxes, targets.mask,
                                                 frames, builder, resolved))

        # JLN on the slots that carry a person.
        boxes_mm = boxes * cfg.cube_size_mm
        # In 'ground_truth' training the joint network runs on the ground-truth roots instead
        # (in _joint_losses), so the per-slot poses stay zero.
        run_slots = targets is None or loss.train_proposals == "matched"
        jln = valid  # the slots the joint network runs on
        if targets is not None and targets.joint_mask is not None and matched is not None:
            jln = valid & torch.gather(targets.joint_people, 1, matched.clamp(min=0))
        joints = self._joints(frames, builder, resolved, roots, boxes_mm, jln) if run_slots else None
        j = cfg.num_joints
        poses = roots.new_zeros((batch, k, j, 3))
        plane_poses = roots.new_zeros((batch, k, 3, j, 2))
        plane_weights = roots.new_zeros((batch, k, 3, j))
        confidence = roots.new_zeros((batch, k))
        if joints is not None:
            poses = poses.masked_scatter(jln[..., None, None], joints.fused.detach())
            plane_poses = plane_poses.masked_scatter(jln[..., None, None, None], joints.planes.detach())
            plane_weights = plane_weights.masked_scatter(jln[..., None, None], joints.weights.detach())
            confidence = confidence.masked_scatter(jln, joints.confidence.detach())
        kept: dict[str, Any] = {}
        if keep_planes:
            n = cfg.cube_voxels
            planes_in = roots.new_zeros((batch, k, 3, j, n, n))
            origins = roots.new_zeros((batch, k, 3))
            if joints is not None:
                planes_in = planes_in.masked_scatter(jln[..., None, None, None, None], joints.inputs.detach().float())
                origins = origins.masked_scatter(jln[..., None], joints.origins)
            kept = {"person_planes": planes_in, "cube_origins": origins,
                    "cube_spacing_mm": None if joints is None else joints.spacing_mm}

        if targets is not None and matched is not None:  # matched is set whenever targets are
            losses.update(self._joint_losses(loss, joints, matched, jln, targets, frames, builder, resolved, teacher))
        return PoseOutput(poses=poses, scores=scores, valid=valid, roots=roots, boxes=boxes_mm,
                          plane_poses=plane_poses, plane_weights=plane_weights, joint_confidence=confidence,
                          bev_heatmap=det.heatmap.float(), height_heatmaps=height_maps, matched=matched,
                          losses=losses, recovered=recovered, **kept)

    def prepare(self, heatmaps: Any, rig: CameraRig, *, layout: Layout = "auto") -> "PreparedInput":
        """The first geometry stage of :meth:`forward` alone: checks the heatmaps and builds the
        bird's-eye maps (the volume core; the Rust backend releases the GIL). ``model(prepared,
        rig)`` then runs the rest and returns exactly what ``model(heatmaps, rig)`` returns, so a
        thread can prepare frame t+1 while the networks run on frame t (:class:`fastervoxelpose.
        pipeline.Pipeline`)."""
        device = self._device()
        hm, resolved = self._check_heatmaps(heatmaps, rig, layout)
        builder = self._builder(rig, device)
        if hm.requires_grad and not self._warned_no_gradient:
            self._warned_no_gradient = True
            warnings.warn("heatmaps require grad, but the back-projection is not differentiable w.r.t. the heatmaps: "
                          "no gradient reaches them (train the 2D network with its own 2D loss). Pass "
                          "heatmaps.detach() to silence this warning (given once per model)", NoGradientWarning,
                          stacklevel=3)
        batch = hm.detach().to(self._volume_device(builder, device), torch.float32)
        # Each frame is checked and converted for the volume core once, for all of its kernels.
        frames = [builder.prepare(batch[b], layout=resolved) for b in range(batch.shape[0])]
        bev = torch.stack([builder.bev(frame) for frame in frames])
        return PreparedInput(frames, resolved, builder, bev, self.config, self._prepare_key(rig, device))

    def detector_input(self, bev: torch.Tensor, builder: VolumeBuilder) -> torch.Tensor:
        """What the bird's-eye network sees: the maps ``(B, J, X, Y)``, and with
        ``coverage_input`` the rig's coverage maps after them (``(B, J + 2, X, Y)``)."""
        if not self.config.coverage_input:
            return bev
        coverage = torch.tensor(builder.coverage(), device=bev.device, dtype=bev.dtype)
        return torch.cat([bev, coverage.expand(bev.shape[0], -1, -1, -1)], dim=1)

    @staticmethod
    def _prepare_key(rig: CameraRig, device: torch.device) -> tuple:
        return (rig.packed().tobytes(), tuple(rig.image_sizes), str(device))

    # --- stages -----------------------------------------------------------------------------
    def _joints(self, frames: Sequence[PreparedHeatmaps], builder: VolumeBuilder, layout: ResolvedLayout, centres: torch.Tensor,
                boxes_mm: torch.Tensor, select: torch.Tensor) -> _Joints | None:
        """The joint network on the selected proposals (``select`` (B, K)), in batch order."""
        cfg = self.config
        planes, origins = [], []
        for b in range(select.shape[0]):
            idx = torch.nonzero(select[b]).flatten()
            if len(idx) == 0:
                continue
            result = builder.person_planes(frames[b], centres[b, idx].detach().cpu().double(),
                                           boxes_mm[b, idx].detach().cpu().double(),
                                           cube_size_mm=cfg.cube_size_mm, cube_voxels=cfg.cube_voxels,
                                           clip_to_space=cfg.clip_cubes_to_space, layout=layout)
            planes.append(result.planes)
            origins.append(torch.as_tensor(result.origins, dtype=torch.float32))
            spacing = float(result.spacing_mm)
        if not planes:
            return None
        device = self._device()
        planes_t = torch.cat(planes).to(device)  # (P, 3, J, N, N)
        origins_t = torch.cat(origins).to(device)  # (P, 3)
        p, _, j, n, _ = planes_t.shape
        maps = self._run(self.plane_net, planes_t.flatten(0, 1)).float()  # (3P, J, N, N)
        index, peak = soft_argmax_2d(maps, self.config.beta)  # (3P, J, 2), (3P, J)
        # The weight network stays in fp32: it is memory-bound (one input channel), and in bf16
        # autocast it ran 1.2-2.5x slower (4 people at 64^3).
        weights = self.weight_net(maps).reshape(p, 3, j)
        index = index.reshape(p, 3, j, 2)
        plane_origin = torch.stack([origins_t[:, list(pair)] for pair in PLANE_AXES], dim=1)  # (P, 3, 2)
        coords = plane_origin[:, :, None, :] + index * spacing
        return _Joints(fuse_planes(coords, weights), coords, weights, peak.reshape(p, 3 * j).mean(-1), planes_t,
                       origins_t, maps, spacing)

    def _detection_losses(self, loss: LossConfig, det: Any, height_maps: torch.Tensor, matched: torch.Tensor, gt_roots: torch.Tensor,
                          gt_boxes: torch.Tensor, mask: torch.Tensor, frames: Sequence[PreparedHeatmaps],
                          builder: VolumeBuilder, layout: ResolvedLayout) -> dict[str, torch.Tensor]:
        w, space = loss.loss_weights, self.config.space
        losses = {"heatmap_2d": w.heatmap_2d * torch.mean(
            (det.heatmap.float() - bev_target(gt_roots, mask, space, loss.sigma_mm)) ** 2)}
        # Box and offset at the ground truth's nearest cell (the reference: floor, see .training).
        loc = self._world_to_index(gt_roots)
        cells = loc[..., :2].round().long()
        inside = mask & (cells >= 0).all(-1) & (cells[..., 0] < space.voxels[0]) & (cells[..., 1] < space.voxels[1])
        cells = torch.stack([cells[..., 0].clamp(0, space.voxels[0] - 1), cells[..., 1].clamp(0, space.voxels[1] - 1)],
                            dim=-1)
        losses["box"] = w.box * masked_l1(gather_cells(det.size.float(), cells), gt_boxes, inside)
        if det.offset is not None:
            losses["offset"] = w.offset * masked_l1(gather_cells(det.offset.float(), cells),
                                                    loc[..., :2] - cells.to(loc.dtype), inside)
        # 1D: on the matched proposals (reference), or on the ground-truth cells.
        if loss.train_proposals == "matched":
            sel = matched >= 0
            pred = height_maps[sel]
            z = torch.gather(gt_roots[..., 2], 1, matched.clamp(min=0))[sel]
        else:
            sel = inside
            gt_columns = torch.cat([builder.columns(frames[b], cells[b][sel[b]].cpu(), layout=layout)
                                    for b in range(len(cells))]).to(height_maps.device)
            pred = self._run(self.height, gt_columns).float() if len(gt_columns) else height_maps[:0].flatten(0, 1)
            z = gt_roots[..., 2][sel]
        if len(pred):
            losses["heatmap_1d"] = w.heatmap_1d * torch.mean((pred - height_target(z, space, loss.sigma_mm)) ** 2)
        else:
            losses["heatmap_1d"] = height_maps.sum() * 0.0
        return losses

    def _joint_losses(self, loss: LossConfig, joints: _Joints | None, matched: torch.Tensor, valid: torch.Tensor, targets: PoseTargets,
                      frames: Sequence[PreparedHeatmaps], builder: VolumeBuilder, layout: ResolvedLayout,
                      teacher: nn.Module | None = None) -> dict[str, torch.Tensor]:
        cfg, w = self.config, loss.loss_weights
        if loss.train_proposals == "ground_truth":
            mask = targets.joint_people
            gt_roots = pose_root(targets.poses, cfg.root_joints)
            gt_boxes = box_targets(targets.poses, gt_roots, targets.weights, cfg.box_margin_mm,
                                   cfg.cube_size_mm, cfg.visibility_threshold)
            joints = self._joints(frames, builder, layout, gt_roots, gt_boxes * cfg.cube_size_mm, mask)
            truth, vis = targets.poses[mask], targets.weights[mask]
        else:
            b_idx, k_idx = torch.nonzero(valid, as_tuple=True)
            m_idx = matched[b_idx, k_idx]
            truth, vis = targets.poses[b_idx, m_idx], targets.weights[b_idx, m_idx]
        if joints is None:
            # graph-connected zeros, so that backward() works on batches without a match
            zero = torch.stack([p.sum() for p in [*self.plane_net.parameters(), *self.weight_net.parameters()]]).sum() * 0.0
            return {"plane": zero, "fused": zero, **({"distill": zero} if teacher is not None else {})}
        plane, fused = joint_losses(joints.planes, joints.fused, truth, vis)
        out = {"plane": w.plane * plane, "fused": w.fused * fused}
        if teacher is not None:
            with torch.no_grad():
                taught = teacher(joints.inputs.flatten(0, 1).float())
            out["distill"] = w.distill * plane_distillation(joints.maps, taught, cfg.beta)
        return out

    # --- helpers ----------------------------------------------------------------------------
    def _run(self, net: nn.Module, x: torch.Tensor) -> Any:
        """Runs a CNN, in bf16 autocast and channels-last when :meth:`optimize_for_inference` asked."""
        # bf16 only at inference; the 1D height network is faster in fp32
        if not self._bf16 or self.training or x.dim() != 4:
            return net(x)
        x = x.contiguous(memory_format=torch.channels_last)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16):
            out = net(x)
        if isinstance(out, BirdsEyeOutput):
            return BirdsEyeOutput(out.heatmap.float(), out.size.float(), None if out.offset is None else out.offset.float())
        return out.float()

    def _device(self) -> torch.device:
        return next(self.parameters()).device

    def _index_to_world(self, index: torch.Tensor) -> torch.Tensor:
        space = self.config.space
        origin = torch.as_tensor(space.origin_mm, dtype=torch.float32, device=index.device)
        spacing = torch.as_tensor(space.spacing_mm, dtype=torch.float32, device=index.device)
        return origin + index * spacing

    def _world_to_index(self, points: torch.Tensor) -> torch.Tensor:
        space = self.config.space
        origin = torch.as_tensor(space.origin_mm, dtype=torch.float32, device=points.device)
        spacing = torch.as_tensor(space.spacing_mm, dtype=torch.float32, device=points.device)
        return (points - origin) / spacing

    def _volume_device(self, builder: VolumeBuilder, device: torch.device) -> torch.device:
        return torch.device("cpu") if builder.backend == "rust" else device

    def _builder(self, rig: CameraRig, device: torch.device) -> VolumeBuilder:
        cfg = self.config
        backend = cfg.volume_backend
        if backend == "auto":
            backend = "rust" if device.type == "cpu" else "torch"
        key = (rig.packed().tobytes(), tuple(rig.image_sizes), backend)
        builder = self._builders.get(key)
        if builder is None:
            logger.debug("building a %s volume builder for a rig of %d views", backend, len(rig))
            builder = VolumeBuilder(rig, cfg.space, cfg.heatmap_geometry, aggregation=cfg.aggregation,
                                    backend=backend)
            self._builders[key] = builder
            while len(self._builders) > _MAX_CACHED_BUILDERS:
                self._builders.popitem(last=False)
        else:
            self._builders.move_to_end(key)
        return builder

    def _check_heatmaps(self, heatmaps: Any, rig: CameraRig, layout: Layout) -> tuple[torch.Tensor, ResolvedLayout]:
        if not isinstance(rig, CameraRig):
            raise ValueError(f"rig: expected a CameraRig, got {type(rig).__name__}")
        if isinstance(heatmaps, np.ndarray):
            heatmaps = torch.from_numpy(heatmaps)
        if not isinstance(heatmaps, torch.Tensor):
            raise ValueError(f"heatmaps: expected a torch tensor or numpy array, got {type(heatmaps).__name__}")
        if not heatmaps.is_floating_point():
            raise ValueError(f"heatmaps: expected floating-point values, got {heatmaps.dtype}")
        j = self.config.num_joints
        w, h = self.config.heatmap_geometry.heatmap_size
        v = len(rig)
        shape = tuple(heatmaps.shape)
        expected = f"(B, V={v}, J={j}, H={h}, W={w}) or (B, V={v}, H={h}, W={w}, J={j})"
        if len(shape) != 5:
            raise ValueError(f"heatmaps: expected 5 dimensions {expected}, got shape {shape}")
        if shape[0] < 1:
            raise ValueError(f"heatmaps: expected a batch of at least one frame, got shape {shape}")
        if shape[1] != v:
            raise ValueError(f"heatmaps: expected {v} views (one per rig camera) in {expected}, got shape {shape}")
        first, last = shape[2:] == (j, h, w), shape[2:] == (h, w, j)
        if layout == "auto":
            if not (first or last):
                raise ValueError(f"heatmaps: expected {expected}, got shape {shape}")
            return heatmaps, "channel_first" if first else "channel_last"
        if layout == "channel_first" and first:
            return heatmaps, "channel_first"
        if layout == "channel_last" and last:
            return heatmaps, "channel_last"
        if layout not in ("channel_first", "channel_last"):
            raise ValueError(f"layout: expected 'auto', 'channel_first' or 'channel_last', got {layout!r}")
        raise ValueError(f"heatmaps: expected {expected.split(' or ')[layout == 'channel_last']} for "
                         f"layout={layout!r}, got shape {shape}")
