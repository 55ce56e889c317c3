"""Typed configuration of the Faster VoxelPose model.

A plain dataclass that round-trips through a JSON-compatible dict (:meth:`ModelConfig.to_dict`,
:meth:`ModelConfig.from_dict`), which is what checkpoints store. The presets carry the reference
values (docs/METHOD.md §7.1).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any, Literal

import numpy as np

from .array_ops import ROOT_REFINEMENTS
from .coverage import COVERAGE_CHANNELS
from .geometry import HeatmapGeometry
from .space import Space, regrid_space

__all__ = ["ModelConfig", "TRAINING_ONLY_KEYS"]

VolumeBackendName = Literal["auto", "rust", "torch"]

#: Keys that configs written before the losses got their own configuration
#: (:class:`fastervoxelpose.models.losses.LossConfig`) carry: :meth:`ModelConfig.from_dict` drops
#: them, and the training config reads them from ``model.overrides`` into its ``loss`` section.
TRAINING_ONLY_KEYS = ("sigma_mm", "match_radius_mm", "box_tolerance", "train_proposals", "loss_weights")


@dataclass(frozen=True)
class ModelConfig:
    """Everything :class:`fastervoxelpose.models.FasterVoxelPose` needs besides the camera rig, to
    run; what only training needs (the loss targets and weights) is a
    :class:`fastervoxelpose.models.losses.LossConfig`, given to ``forward`` with the targets.

    Args:
        space: the capture space of the detection network (HDN); X and Y, and Z, divisible by 4.
        heatmap_geometry: how each view's image maps to its heatmap (all views alike).
        num_joints: heatmap channels / joints per pose.
        skeleton: the joint definition's name (e.g. ``"panoptic15"``, ``"coco17"``).
        root_joints: joints whose mean is the root the detector finds (``(2,)`` mid-hip for
            panoptic15, ``(11, 12)`` the hips for coco17).
        cube_size_mm, cube_voxels: the per-person cube of the joint network (2000 mm, 64).
        detector_width, joint_width: the trunk widths of the bird's-eye network and of the plane
            network (32, the reference; 16 halves the channels of every layer: the CPU-sized
            variants of docs/MODEL_ZOO.md).
        weight_width: the weight network's convolution channels (32, the reference; its hidden
            layer is twice as wide).
        max_people: top-K proposals per frame.
        min_score: a proposal is valid when 2D peak x 1D peak exceeds this.
        beta: soft-argmax inverse temperature (100).
        offset_head: the paper's sub-voxel x-y offset branch (the released reference removed it).
        root_refinement: where in its bird's-eye cell a proposal's root is
            (:func:`~fastervoxelpose.core.array_ops.proposal_xy`): ``"peak"``, the vertex of a
            parabola through the root heatmap's peak and its neighbours, per axis (the default);
            ``"offset"``, the offset branch's output (needs ``offset_head``); ``"none"``, the
            cell centre (the reference). The shipped models' offset branches learned offsets
            of ~0 (docs/MODEL_ZOO.md), so ``"peak"`` serves them too.
        height_refinement: sub-bin height from a parabola through the 1D peak and its neighbours
            (the reference takes the integer bin).
        aggregation: view aggregation of the back-projection (``"mean"`` as the reference).
        coverage_input: the bird's-eye network also sees the rig's camera coverage maps
            (:mod:`fastervoxelpose.core.coverage`; the ``universal`` model's detector). Needs ``"mean"``.
        volume_backend: ``"rust"`` (CPU core), ``"torch"`` (grid_sample, any device) or
            ``"auto"``: rust when the model is on the CPU, torch otherwise.
        clip_cubes_to_space: zero person-cube voxels outside ``space`` (the reference does).
        box_margin_mm: added to twice the largest root-to-joint extent for the box target (200).
        visibility_threshold: joints with visibility above this count for the box target (0.1).

    ``box_margin_mm`` and ``visibility_threshold`` define the ground-truth box that the box head
    learns and that the held-out evaluation scores against, so they stay with the model.
    """

    space: Space
    heatmap_geometry: HeatmapGeometry
    num_joints: int = 15
    skeleton: str = "panoptic15"
    root_joints: tuple[int, ...] = (2,)
    cube_size_mm: float = 2000.0
    cube_voxels: int = 64
    detector_width: int = 32
    joint_width: int = 32
    weight_width: int = 32
    max_people: int = 10
    min_score: float = 0.3
    beta: float = 100.0
    offset_head: bool = True
    root_refinement: Literal["peak", "offset", "none"] = "peak"
    height_refinement: bool = True
    aggregation: Literal["mean", "visible"] = "mean"
    coverage_input: bool = False
    volume_backend: VolumeBackendName = "auto"
    clip_cubes_to_space: bool = True
    box_margin_mm: float = 200.0
    visibility_threshold: float = 0.1

    def __post_init__(self) -> None:
        if not isinstance(self.space, Space):
            raise ValueError(f"space: expected a Space, got {type(self.space).__name__}")
        if not isinstance(self.heatmap_geometry, HeatmapGeometry):
            raise ValueError(f"heatmap_geometry: expected a HeatmapGeometry, got {type(self.heatmap_geometry).__name__}")
        for axis, n in zip("xyz", self.space.voxels):
            if n % 4:
                raise ValueError(f"space: expected voxels divisible by 4 (two pooling stages), got {n} along {axis}")
        if not isinstance(self.num_joints, int) or self.num_joints < 1:
            raise ValueError(f"num_joints: expected a positive integer, got {self.num_joints!r}")
        roots = tuple(int(j) for j in self.root_joints)
        if not roots or any(j < 0 or j >= self.num_joints for j in roots):
            raise ValueError(f"root_joints: expected joint indices in [0, {self.num_joints}), got {self.root_joints!r}")
        object.__setattr__(self, "root_joints", roots)
        if not isinstance(self.cube_voxels, int) or self.cube_voxels < 4 or self.cube_voxels % 4:
            raise ValueError(f"cube_voxels: expected a multiple of 4, got {self.cube_voxels!r}")
        for name in ("detector_width", "joint_width", "weight_width"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 2 or value % 2:
                raise ValueError(f"{name}: expected an even number of channels >= 2, got {value!r}")
        n_cells = self.space.voxels[0] * self.space.voxels[1]
        if not isinstance(self.max_people, int) or not 1 <= self.max_people <= n_cells:
            raise ValueError(f"max_people: expected an integer in [1, {n_cells}], got {self.max_people!r}")
        for name in ("cube_size_mm", "beta"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a finite value > 0, got {value!r}")
        if self.root_refinement not in ROOT_REFINEMENTS:
            raise ValueError(f"root_refinement: expected one of {list(ROOT_REFINEMENTS)}, got {self.root_refinement!r}")
        if self.root_refinement == "offset" and not self.offset_head:
            raise ValueError("root_refinement: 'offset' needs the offset branch (offset_head: true)")
        if self.aggregation not in ("mean", "visible"):
            raise ValueError(f"aggregation: expected 'mean' or 'visible', got {self.aggregation!r}")
        if not isinstance(self.coverage_input, bool):
            raise ValueError(f"coverage_input: expected true or false, got {self.coverage_input!r}")
        if self.coverage_input and self.aggregation != "mean":
            raise ValueError(f"coverage_input: needs aggregation 'mean' (the coverage maps are shares of the "
                             f"views), got aggregation {self.aggregation!r}")
        if self.volume_backend not in ("auto", "rust", "torch"):
            raise ValueError(f"volume_backend: expected 'auto', 'rust' or 'torch', got {self.volume_backend!r}")

    @property
    def detector_channels(self) -> int:
        """Input channels of the bird's-eye network: one per joint, plus the coverage maps."""
        return self.num_joints + (COVERAGE_CHANNELS if self.coverage_input else 0)

    # --- presets ----------------------------------------------------------------------------------
    @classmethod
    def panoptic(cls, **overrides: Any) -> "ModelConfig":
        """CMU Panoptic: 8 x 8 x 2 m at (0, -500, 800) mm, 80 x 80 x 20 voxels, 15 joints,
        1920x1080 images letterboxed to 960x512, 240x128 heatmaps, top-10, min score 0.3."""
        base = cls(space=Space((8000.0, 8000.0, 2000.0), (0.0, -500.0, 800.0), (80, 80, 20)),
                   heatmap_geometry=HeatmapGeometry.letterbox((1920, 1080), (960, 512), (240, 128)),
                   num_joints=15, skeleton="panoptic15", root_joints=(2,), max_people=10, min_score=0.3)
        return replace(base, **overrides)

    @classmethod
    def shelf(cls, **overrides: Any) -> "ModelConfig":
        """Shelf: 8 x 8 x 2 m at (450, -320, 800) mm, 17 COCO joints, 1032x776 images
        letterboxed to 800x608, 200x152 heatmaps, top-10, min score 0.1."""
        base = cls(space=Space((8000.0, 8000.0, 2000.0), (450.0, -320.0, 800.0), (80, 80, 20)),
                   heatmap_geometry=HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152)),
                   num_joints=17, skeleton="coco17", root_joints=(11, 12), max_people=10, min_score=0.1)
        return replace(base, **overrides)

    # --- dict round trip ------------------------------------------------------------------------
    def adapted(self, space: Space | None = None, geometry: HeatmapGeometry | None = None,
                min_score: float | None = None, regrid: bool = False) -> "ModelConfig":
        """This configuration pointed at another capture space, heatmap geometry or detection
        threshold. The networks are fully convolutional, so the same weights serve; only what a
        voxel and a heatmap pixel mean must stay those of training.

        Args:
            space: the new capture space; with ``regrid``, it is regridded to this
                configuration's voxel spacing first (:func:`~fastervoxelpose.core.space.regrid_space`:
                the same box, voxel counts rounded to multiples of 4).
            geometry: the new heatmap geometry (any heatmap size: the networks are fully
                convolutional).
            min_score: the new detection threshold.
            regrid: see ``space``.

        Returns:
            A new configuration (this one when nothing is given).

        """
        changes: dict[str, Any] = {}
        if space is not None:
            changes["space"] = regrid_space(space, [float(v) for v in self.space.spacing_mm]) if regrid else space
        if geometry is not None:
            changes["heatmap_geometry"] = geometry
        if min_score is not None:
            changes["min_score"] = float(min_score)
        return replace(self, **changes) if changes else self

    def to_dict(self) -> dict[str, Any]:
        """A JSON-compatible dict; :meth:`from_dict` rebuilds an equal config."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Space):
                value = {"size_mm": list(value.size_mm), "center_mm": list(value.center_mm),
                         "voxels": list(value.voxels)}
            elif isinstance(value, HeatmapGeometry):
                value = {"image_size": list(value.image_size), "heatmap_size": list(value.heatmap_size),
                         "image_to_heatmap": value.image_to_heatmap.tolist()}
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        """The config of a :meth:`to_dict` dict. The training-only keys of older checkpoints and
        ONNX folders (:data:`TRAINING_ONLY_KEYS`) are dropped: they never changed what the
        model computes at inference.

        Raises:
            ValueError: a key that is neither a field nor one of those.
        """
        known = {f.name for f in fields(cls)}
        d = {k: v for k, v in d.items() if k not in TRAINING_ONLY_KEYS}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"config: unknown keys {unknown}")
        s = d["space"]
        d["space"] = Space(tuple(s["size_mm"]), tuple(s["center_mm"]), tuple(s["voxels"]))
        g = d["heatmap_geometry"]
        d["heatmap_geometry"] = HeatmapGeometry(tuple(g["image_size"]), tuple(g["heatmap_size"]),
                                                np.asarray(g["image_to_heatmap"], dtype=np.float64))
        if "root_joints" in d:
            d["root_joints"] = tuple(d["root_joints"])
        return cls(**d)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ModelConfig) and self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]
