"""Training targets, proposal matching and the losses (docs/METHOD.md §4.5, §6.1, §6.2).

Deviations from the reference code, on purpose (docs/METHOD.md §16):

* The box (and offset) supervision sits at the ground truth's *nearest* cell, where the 2D
  Gaussian target peaks and where inference reads the heads; the reference uses the floor
  index, so its box supervision can sit one cell off the heatmap peak.
* The box loss covers exactly the ground-truth people; the reference's mask
  (``arange(max_people) <= num_people``) includes one padding slot with box (0, 0) at cell 0.
* The 2D and 1D Gaussian targets are evaluated on the whole grid; the reference truncates them
  at 3 sigma (values below exp(-4.5) = 0.011 there).
* Roots outside the space get no box/offset supervision (the reference asserts).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

import torch

from ..core.space import Space
from .ops import PLANE_AXES

__all__ = ["LossConfig", "LossWeights", "TrainProposals", "PoseTargets", "box_targets", "bev_target", "height_target", "match_proposals",
           "substitute_boxes", "gather_cells", "masked_l1", "joint_losses", "plane_distillation"]


TrainProposals = Literal["matched", "ground_truth"]


@dataclass(frozen=True)
class LossWeights:
    """Weights of the training losses. 2D, 1D, box and fused come from the reference code
    (docs/METHOD.md §6.2); offset (0.1) from the paper, whose released code has no offset head."""

    heatmap_2d: float = 1.0
    heatmap_1d: float = 1.0
    box: float = 0.1
    offset: float = 0.1
    plane: float = 1.0
    fused: float = 5.0
    # ours: the plane-heatmap distillation from a teacher's joint network (``model.teacher``);
    # 0 without a teacher
    distill: float = 0.0


@dataclass(frozen=True)
class LossConfig:
    """How :meth:`FasterVoxelPose.forward <fastervoxelpose.models.FasterVoxelPose.forward>` trains
    when it is given targets: the loss targets, the proposal matching and the loss weights. The
    training side owns it (the ``loss`` section of a training config); the model's
    :class:`~fastervoxelpose.core.config.ModelConfig` holds only what inference needs.

    Args:
        sigma_mm: sigma of the 2D and 1D root heatmap targets (200 mm).
        match_radius_mm: a proposal matches the nearest ground-truth root within this (500).
        box_tolerance: a predicted box narrower than ground truth minus this (a fraction of the
            cube size) is replaced by the ground-truth box (0.1).
        train_proposals: what the joint network trains on: ``"matched"`` (the reference: detector
            proposals matched to ground truth) or ``"ground_truth"`` (the ground-truth roots and
            boxes, for both the height and the joint network: stable, used to pre-train).
        loss_weights: a :class:`LossWeights` (or a mapping of its fields).

    Raises:
        ValueError: a value out of range or an unknown loss weight, naming the field.
    """

    sigma_mm: float = 200.0
    match_radius_mm: float = 500.0
    box_tolerance: float = 0.1
    train_proposals: TrainProposals = "matched"
    loss_weights: LossWeights = field(default_factory=LossWeights)

    def __post_init__(self) -> None:
        for name in ("sigma_mm", "match_radius_mm"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a finite value > 0, got {value!r}")
        if not (isinstance(self.box_tolerance, (int, float)) and 0 <= self.box_tolerance < math.inf):
            raise ValueError(f"box_tolerance: expected a finite value >= 0, got {self.box_tolerance!r}")
        if self.train_proposals not in ("matched", "ground_truth"):
            raise ValueError(f"train_proposals: expected 'matched' or 'ground_truth', got {self.train_proposals!r}")
        if isinstance(self.loss_weights, dict):
            known = {f.name for f in fields(LossWeights)}
            unknown = sorted(set(self.loss_weights) - known)
            if unknown:
                raise ValueError(f"loss_weights: unknown keys {unknown} (known: {sorted(known)})")
            object.__setattr__(self, "loss_weights", LossWeights(**self.loss_weights))
        if not isinstance(self.loss_weights, LossWeights):
            raise ValueError(f"loss_weights: expected a LossWeights or a mapping, got "
                             f"{type(self.loss_weights).__name__}")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-compatible dict; ``LossConfig(**d)`` rebuilds an equal config."""
        return asdict(self)


@dataclass
class PoseTargets:
    """Ground truth of a batch.

    Args:
        poses: ``(B, M, J, 3)`` world mm; people ``m >= num_people[b]`` are padding.
        num_people: ``(B,)`` people per sample.
        visibility: ``(B, M, J)`` joint weights (1 when None): joints with weight 0 count for
            nothing in the joint losses, and joints above the visibility threshold set the box.
        joint_mask: ``(B, M)`` bool, the people the joint network trains on (None: all of them);
            the detection losses always cover every person. A cheaper training step: the joint
            network's cost grows with the people it sees (``optim.joint_people``).
    """

    poses: torch.Tensor
    num_people: torch.Tensor
    visibility: torch.Tensor | None = None
    joint_mask: torch.Tensor | None = None

    def checked(self, batch: int, joints: int, device: torch.device) -> "PoseTargets":
        poses = torch.as_tensor(self.poses, dtype=torch.float32).to(device)
        if poses.dim() != 4 or poses.shape[0] != batch or poses.shape[2] != joints or poses.shape[3] != 3:
            raise ValueError(f"targets.poses: expected (B={batch}, M, J={joints}, 3), got {tuple(poses.shape)}")
        num = torch.as_tensor(self.num_people).to(device=device, dtype=torch.long).reshape(-1)
        if num.shape != (batch,) or bool((num < 0).any()) or bool((num > poses.shape[1]).any()):
            raise ValueError(f"targets.num_people: expected (B={batch},) counts in [0, M={poses.shape[1]}], "
                             f"got {num.tolist()}")
        if self.visibility is None:
            vis = poses.new_ones(poses.shape[:3])
        else:
            vis = torch.as_tensor(self.visibility, dtype=torch.float32).to(device)
            if vis.shape != poses.shape[:3]:
                raise ValueError(f"targets.visibility: expected {tuple(poses.shape[:3])}, got {tuple(vis.shape)}")
        joint_mask = None
        if self.joint_mask is not None:
            joint_mask = torch.as_tensor(self.joint_mask).to(device)
            if joint_mask.shape != poses.shape[:2] or joint_mask.dtype != torch.bool:
                raise ValueError(f"targets.joint_mask: expected a bool tensor {tuple(poses.shape[:2])}, got "
                                 f"{joint_mask.dtype} {tuple(joint_mask.shape)}")
        return PoseTargets(poses, num, vis, joint_mask)

    @property
    def weights(self) -> torch.Tensor:
        """``(B, M, J)`` the visibility, ones when none was given."""
        if self.visibility is None:
            return self.poses.new_ones(self.poses.shape[:3])
        return self.visibility

    @property
    def mask(self) -> torch.Tensor:
        """``(B, M)`` True for real people."""
        m = self.poses.shape[1]
        return torch.arange(m, device=self.poses.device)[None] < self.num_people[:, None]

    @property
    def joint_people(self) -> torch.Tensor:
        """``(B, M)`` True for the real people the joint network trains on."""
        return self.mask if self.joint_mask is None else self.mask & self.joint_mask


def box_targets(poses: torch.Tensor, roots: torch.Tensor, visibility: torch.Tensor, margin_mm: float,
                cube_size_mm: float, threshold: float) -> torch.Tensor:
    """``(B, M, 2)`` box widths in x and y over the cube size: (2 max |joint - root| over the
    visible joints + margin) / cube size."""
    extent = (poses[..., :2] - roots[..., None, :2]).abs()
    extent = torch.where((visibility > threshold)[..., None], extent, torch.zeros_like(extent))
    return (2 * extent.amax(-2) + margin_mm) / cube_size_mm


def _axis(space: Space, axis: int, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(space.axis_centres(axis), dtype=torch.float32, device=device)


def bev_target(roots: torch.Tensor, mask: torch.Tensor, space: Space, sigma_mm: float) -> torch.Tensor:
    """``(B, X, Y)``: max over people of a 2D Gaussian (sigma in mm) at each root's x-y."""
    dev = roots.device
    gx, gy = _axis(space, 0, dev), _axis(space, 1, dev)
    dx = (gx[None, None, :] - roots[..., 0:1]) ** 2  # (B, M, X)
    dy = (gy[None, None, :] - roots[..., 1:2]) ** 2  # (B, M, Y)
    g = torch.exp(-(dx[..., :, None] + dy[..., None, :]) / (2 * sigma_mm ** 2))
    g = torch.where(mask[..., None, None], g, torch.zeros_like(g))
    if g.shape[1] == 0:
        return roots.new_zeros((roots.shape[0], len(gx), len(gy)))
    return g.amax(1).clamp(0, 1)


def height_target(z: torch.Tensor, space: Space, sigma_mm: float) -> torch.Tensor:
    """``(P,)`` root heights -> ``(P, Z)`` 1D Gaussians over the space's z bins."""
    gz = _axis(space, 2, z.device)
    return torch.exp(-(gz[None] - z[:, None]) ** 2 / (2 * sigma_mm ** 2))


def match_proposals(centres: torch.Tensor, candidate: torch.Tensor, roots: torch.Tensor, mask: torch.Tensor,
                    radius_mm: float) -> torch.Tensor:
    """``(B, K)`` index of the nearest real ground-truth root within ``radius_mm`` of each
    candidate proposal (3D distance), -1 for none.

    Args:
        centres: ``(B, K, 3)``; candidate: ``(B, K)`` bool; roots: ``(B, M, 3)``; mask: ``(B, M)``.
    """
    if roots.shape[1] == 0:
        return torch.full(centres.shape[:2], -1, dtype=torch.long, device=centres.device)
    dist = torch.cdist(centres.double(), roots.double())  # (B, K, M)
    dist = torch.where(mask[:, None, :], dist, torch.full_like(dist, float("inf")))
    best, index = dist.min(-1)
    ok = candidate & (best <= radius_mm)
    return torch.where(ok, index, torch.full_like(index, -1))


def substitute_boxes(predicted: torch.Tensor, truth: torch.Tensor, tolerance: float) -> torch.Tensor:
    """Training-time box substitution (docs/METHOD.md §4.5): where either predicted width is narrower than the
    ground truth's minus ``tolerance``, both widths become the ground truth's. ``(P, 2)``."""
    narrow = (predicted < truth - tolerance).any(-1, keepdim=True)
    return torch.where(narrow, truth, predicted)


def gather_cells(maps: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """``(B, C, X, Y)`` at ``(B, K, 2)`` integer cells -> ``(B, K, C)``."""
    b, c, _, ny = maps.shape
    flat = cells[..., 0] * ny + cells[..., 1]
    return maps.flatten(2).gather(2, flat[:, None, :].expand(b, c, -1)).transpose(1, 2)


def masked_l1(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean absolute error over the entries where ``mask`` (broadcast to the last dim) holds;
    a graph-connected zero when none do."""
    m = mask[..., None].expand_as(prediction)
    if not bool(m.any()):
        return prediction.sum() * 0.0
    return (prediction[m] - target[m]).abs().mean()


def joint_losses(plane_coords: torch.Tensor, fused: torch.Tensor, truth: torch.Tensor,
                 visibility: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference's joint losses over P matched proposals: the sum of the three per-plane L1
    and the fused 3D L1, each a mean over all elements with prediction and target multiplied by
    the visibility (so invisible joints count as zero error).

    Args:
        plane_coords: ``(P, 3, J, 2)`` world mm on the xy, xz, yz planes; fused: ``(P, J, 3)``;
        truth: ``(P, J, 3)``; visibility: ``(P, J)``.
    """
    vis = visibility[..., None]
    plane = fused.new_zeros(())
    for p, pair in enumerate(PLANE_AXES):
        plane = plane + ((plane_coords[:, p] - truth[..., list(pair)]) * vis).abs().mean()
    return plane, ((fused - truth) * vis).abs().mean()


def plane_distillation(student_maps: torch.Tensor, teacher_maps: torch.Tensor, beta: float) -> torch.Tensor:
    """KL(teacher || student) of the soft-argmax distributions, ``softmax(beta x map)`` over the
    N x N cells of each plane heatmap, in nats, a mean over the maps. The soft-argmax reads a
    joint as the mean of that distribution, so matching it passes on where the teacher is
    unsure, which the ground-truth coordinates alone do not.

    Args:
        student_maps, teacher_maps: ``(..., N, N)`` plane heatmaps (the teacher's detached).
        beta: the soft-argmax sharpness (``ModelConfig.beta``).
    """
    log_s = torch.log_softmax(beta * student_maps.flatten(-2).float(), dim=-1)
    log_t = torch.log_softmax(beta * teacher_maps.flatten(-2).float(), dim=-1)
    return (log_t.exp() * (log_t - log_s)).sum(-1).mean()
