"""Training configuration: typed dataclasses read from YAML.

A file has five sections, each a dataclass below (``loss`` is the model's
:class:`~fastervoxelpose.models.losses.LossConfig`; optional); unknown keys raise a ``ValueError`` naming
the file and the key, and relative paths are resolved against the config file's folder::

    name: shelf
    seed: 0
    model:   {preset: shelf, overrides: {cube_voxels: 32}}
    data:    {source: synthetic, rig: builtin:shelf, poses: mocap, mocap: ../../shared/data/mocap_cmu}
    optim:   {lr: 1.0e-3, schedule: cosine, warmup_steps: 20, ground_truth_proposal_steps: 200}
    loss:    {sigma_mm: 200, loss_weights: {fused: 5.0}}
    run:     {steps: 600, batch_size: 2, checkpoint_every: 50, output_dir: runs/shelf}
"""

from __future__ import annotations

import copy
import typing
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, Optional

import yaml  # type: ignore[import-untyped]

from ..core.config import TRAINING_ONLY_KEYS, ModelConfig
from ..core.geometry import HeatmapGeometry
from ..core.space import Space
from ..core.validation import read_yaml_mapping
from ..models.losses import LossConfig
from ..runtime.zoo import MODELS

__all__ = ["ModelSection", "RandomRigs", "DataSection", "OptimSection", "RunSection", "TrainingConfig", "load_config",
           "build_model_config", "build_loss_config", "PRESETS"]

PRESETS = ("panoptic", "shelf", "campus", "none")


@dataclass
class ModelSection:
    """``preset``: ``panoptic`` / ``shelf`` / ``campus`` (docs/METHOD.md §7.1) or ``none`` (then
    ``overrides`` must hold a whole :meth:`ModelConfig.to_dict`); ``overrides``: keys of
    :meth:`ModelConfig.to_dict`, merged into the preset (nested dicts key by key); ``init``: start from
    these weights, a shipped model name (``shelf``...) or a checkpoint path (the networks must
    have the same shapes; the optimizer starts fresh). The loss keys that older configs set here
    (``sigma_mm``, ``match_radius_mm``, ``box_tolerance``, ``train_proposals``, ``loss_weights``)
    still work: they are read into the ``loss`` section (:func:`build_loss_config`). ``teacher``:
    a shipped model name or checkpoint path whose plane network teaches this one's (the
    ``distill`` loss, weighted by ``loss.loss_weights.distill``, which must then be > 0): a
    narrow model learns from a wide one on the same planes. ``detector_init``: after ``init``,
    the detection networks (bird's-eye and height) from these weights instead, a shipped model
    name or a checkpoint path of the same detector shapes: a joint network trained on with
    another model's detector (with ``optim.train_detector: false``, the detector kept as it is)."""

    preset: str = "shelf"
    overrides: dict[str, Any] = field(default_factory=dict)
    init: Optional[str] = None
    teacher: Optional[str] = None
    detector_init: Optional[str] = None


@dataclass
class RandomRigs:
    """Randomised rigs (``data.random_rigs``): every optimizer step draws a new camera rig and
    capture space, shared by the step's scenes (and by every rank of a distributed run).

    The space keeps the model preset's voxel spacing (mm per voxel); its x and y voxel counts are
    drawn from ``space_voxels_xy`` (multiples of 4), z keeps the preset's count. The cameras
    stand on a ring around the space centre (azimuths evenly spaced plus jitter), at a distance of
    ``radius`` x half the space's mean x-y size, at ``height_mm``, each looking at a point inside
    the space (``look_at_jitter`` x half-size from the centre, at ``look_at_height_mm``), rolled
    by ``N(0, roll_deg)``. All cameras of a rig share one image size (one of ``image_sizes``) and
    one heatmap geometry (the image letterboxed to 4 x a ``heatmap_sizes`` entry, stride 4);
    each camera draws its horizontal field of view from ``fov_deg`` and its radial distortion
    ``k1``, ``k2``. Ranges are ``[low, high]``, drawn uniformly.
    """

    cameras: list[int] = field(default_factory=lambda: [3, 12])
    space_voxels_xy: list[int] = field(default_factory=lambda: [48, 120])
    space_center_jitter_mm: float = 2000.0
    space_center_z_mm: list[float] = field(default_factory=lambda: [800.0, 1000.0])
    radius: list[float] = field(default_factory=lambda: [0.3, 1.8])
    height_mm: list[float] = field(default_factory=lambda: [800.0, 3500.0])
    look_at_jitter: float = 0.4
    look_at_height_mm: list[float] = field(default_factory=lambda: [0.0, 1500.0])
    roll_deg: float = 3.0
    fov_deg: list[float] = field(default_factory=lambda: [28.0, 75.0])
    k1: list[float] = field(default_factory=lambda: [-0.3, 0.05])
    k2: list[float] = field(default_factory=lambda: [-0.05, 0.25])
    image_sizes: list[list[int]] = field(default_factory=lambda: [[1032, 776], [1920, 1080], [360, 288], [1280, 720],
                                                                  [1088, 1920], [640, 480]])
    heatmap_sizes: list[list[int]] = field(default_factory=lambda: [[200, 152], [200, 160], [240, 128]])

    def check(self, where: str) -> None:
        """Raises a ``ValueError`` naming the first bad field."""
        def rng(name: str, lo_min: float, hi_max: float = float("inf")) -> None:
            v = getattr(self, name)
            if not (isinstance(v, (list, tuple)) and len(v) == 2 and lo_min <= v[0] <= v[1] <= hi_max):
                raise ValueError(f"{where}data.random_rigs.{name}: expected [low, high] with {lo_min} <= low <= high"
                                 f"{'' if hi_max == float('inf') else f' <= {hi_max}'}, got {v!r}")
        rng("cameras", 2, 64)
        rng("space_voxels_xy", 8)
        if any(int(v) % 4 for v in self.space_voxels_xy):
            raise ValueError(f"{where}data.random_rigs.space_voxels_xy: expected multiples of 4, got {self.space_voxels_xy}")
        rng("space_center_z_mm", -1e5)
        rng("radius", 0.0)
        rng("height_mm", -1e5)
        rng("look_at_height_mm", -1e5)
        rng("fov_deg", 1.0, 170.0)
        rng("k1", -1.0, 1.0)
        rng("k2", -1.0, 1.0)
        for name in ("image_sizes", "heatmap_sizes"):
            sizes = getattr(self, name)
            if not sizes or not all(isinstance(s, (list, tuple)) and len(s) == 2 and min(s) >= 2 for s in sizes):
                raise ValueError(f"{where}data.random_rigs.{name}: expected a non-empty list of [width, height], "
                                 f"got {sizes!r}")
        if self.space_center_jitter_mm < 0 or self.look_at_jitter < 0 or self.roll_deg < 0:
            raise ValueError(f"{where}data.random_rigs: space_center_jitter_mm, look_at_jitter and roll_deg must be "
                             f">= 0, got {self.space_center_jitter_mm}, {self.look_at_jitter}, {self.roll_deg}")


@dataclass
class DataSection:
    """Where training samples come from.

    Args:
        source: ``synthetic`` (scenes generated for ``rig``, §11) or ``panoptic`` (the sequence
            folders in ``panoptic_sequences``, heatmaps of the projected ground truth).
        rig: a rig file in any supported format, or ``builtin:shelf`` / ``builtin:campus`` /
            ``builtin:panoptic`` (the packaged calibrations). With ``random_rigs`` it is the
            validation rig only (seen with the preset's space and heatmap geometry).
        random_rigs: train on a new random rig every step (:class:`RandomRigs`; a mapping of
            its fields, ``{}`` for the defaults), or None (``rig`` only).
        rig_names: camera names, for a Panoptic calibration file.
        poses: ``mocap`` (the CMU pose prior from the folder ``mocap``, augmented), ``pickle``
            (``pose_file``: the reference's ``panoptic_training_pose.pkl`` layout) or
            ``standing`` (one built-in upright COCO-17 pose, for tests).
        holdout_trials: mocap trials (file stems) kept out of training, used by validation.
        pool_size, pool_seed: the augmented pose pool drawn once.
        max_people: people per scene, 1..max_people (reference: Shelf 10, Campus 5).
        heatmap_sigma: the 2D Gaussian sigma in heatmap px (reference: 3, Campus 4).
        detector_noise: the synthetic detector errors and docs/METHOD.md §9.4 augmentation (off: clean 'gt').
        false_positives: add one-view false-positive people (with ``detector_noise``).
        panoptic_sequences, panoptic_interval: Panoptic folders and frame stride.
        workers: data-loader worker processes (0: in the training process).
    """

    source: str = "synthetic"
    rig: str = "builtin:shelf"
    rig_names: Optional[list[str]] = None
    poses: str = "mocap"
    mocap: Optional[str] = None
    pose_file: Optional[str] = None
    holdout_trials: list[str] = field(default_factory=lambda: ["131_03"])
    pool_size: int = 20000
    pool_seed: int = 0
    max_people: int = 10
    heatmap_sigma: float = 3.0
    detector_noise: bool = True
    false_positives: bool = True
    panoptic_sequences: list[str] = field(default_factory=list)
    panoptic_interval: int = 3
    workers: int = 0
    random_rigs: Optional[RandomRigs] = None


@dataclass
class OptimSection:
    """Adam over the detection (HDN) and joint (JLN) networks, trained jointly.

    Args:
        lr: peak learning rate (reference: 1e-4, constant).
        schedule: ``constant`` (reference) or ``cosine`` (linear warm-up, then cosine to
            ``min_lr_ratio`` x lr).
        warmup_steps: linear warm-up length.
        ground_truth_proposal_steps: the first N steps train the joint network on the
            ground-truth roots and boxes (``train_proposals="ground_truth"``); afterwards on the
            detector's matched proposals (reference). With a random detector almost nothing
            matches at first, so this gives the joint network useful steps from step 0.
        hdn_accumulation: 1 (every step), or the reference's 4 with its "drop the 4th batch" quirk
            reproduced (docs/METHOD.md §6.3).
        grad_clip: max gradient norm per network (0: off).
        joint_people: the joint network trains on at most this many people of each scene, drawn
            at random per sample (0: all). Its cost grows with the people it sees (1-10 per
            scene); the detection networks always train on everyone.
        train_detector: False keeps the detection networks (bird's-eye and height) as they
            start (``model.init``, ``model.detector_init``), weights and BatchNorm statistics:
            only the joint network trains, on their proposals (a new joint-network recipe, e.g.
            64^3 cubes, on a trained detector; it also spares the detector's backward pass).
            Needs ``model.init`` or ``model.detector_init``.
        freeze_batchnorm: BatchNorm layers use (and keep) their running statistics while their
            affine weights train: for fine-tuning with small batches; it also makes a
            distributed run compute exactly what one process computes (otherwise each rank
            normalises with its own batch's statistics, as PyTorch DDP does by default).
    """

    lr: float = 1e-4
    schedule: str = "constant"
    warmup_steps: int = 0
    min_lr_ratio: float = 0.05
    ground_truth_proposal_steps: int = 0
    hdn_accumulation: int = 1
    grad_clip: float = 0.0
    joint_people: int = 0
    train_detector: bool = True
    freeze_batchnorm: bool = False


@dataclass
class RunSection:
    """Length, hardware and bookkeeping.

    Args:
        steps, batch_size: optimizer steps and scenes per step.
        device: ``auto`` (CUDA when available), ``cpu`` or ``cuda``.
        precision: ``auto`` (bf16 autocast + channels-last for the 2D networks on CPUs with
            AMX/AVX-512 bf16 and on CUDA), ``bf16`` or ``fp32``.
        threads: torch CPU threads (0: leave torch's default).
        checkpoint_every: steps between checkpoints (a killed run loses at most this many).
        keep_checkpoints: how many recent checkpoints to keep.
        log_every: steps between CSV rows; val_every: steps between validations (0: off).
        val_scenes, val_seed: the held-out validation scenes (seed distinct from training).
        output_dir: the run folder (checkpoints/, train.csv, val.csv, final.safetensors).
        tensorboard: also write TensorBoard scalars (needs the tensorboard package).
        progress: show a progress bar (``auto``: on a terminal only).
        time_limit_s: stop after this much training time (0: no limit), with a checkpoint and
            the final weights written as at the last step.
        keep_freed_memory: on the CPU, glibc keeps freed memory for the next step instead of
            unmapping and page-faulting every large tensor again (:mod:`fastervoxelpose.core.allocator`;
            the numbers computed are the same).
    """

    steps: int = 1000
    batch_size: int = 2
    device: str = "auto"
    precision: str = "auto"
    threads: int = 0
    checkpoint_every: int = 100
    keep_checkpoints: int = 2
    log_every: int = 10
    val_every: int = 0
    val_scenes: int = 16
    val_seed: int = 1_000_003
    output_dir: str = "runs/default"
    tensorboard: bool = False
    progress: str = "auto"
    time_limit_s: float = 0.0
    keep_freed_memory: bool = True


@dataclass
class TrainingConfig:
    name: str = "model"
    seed: int = 0
    model: ModelSection = field(default_factory=ModelSection)
    data: DataSection = field(default_factory=DataSection)
    optim: OptimSection = field(default_factory=OptimSection)
    run: RunSection = field(default_factory=RunSection)
    loss: LossConfig = field(default_factory=LossConfig)
    source_path: Optional[str] = None

    def __post_init__(self) -> None:
        d, o, r = self.data, self.optim, self.run
        if isinstance(r.progress, bool):  # YAML reads a bare on/off as a boolean
            r.progress = "on" if r.progress else "off"
        checks = [
            (self.model.preset in PRESETS, "model.preset", f"one of {PRESETS}", self.model.preset),
            (d.source in ("synthetic", "panoptic"), "data.source", "'synthetic' or 'panoptic'", d.source),
            (d.poses in ("mocap", "pickle", "standing"), "data.poses", "'mocap', 'pickle' or 'standing'", d.poses),
            (d.max_people >= 1, "data.max_people", ">= 1", d.max_people),
            (d.pool_size >= 1, "data.pool_size", ">= 1", d.pool_size),
            (d.heatmap_sigma > 0, "data.heatmap_sigma", "> 0", d.heatmap_sigma),
            (d.workers >= 0, "data.workers", ">= 0", d.workers),
            (o.lr > 0, "optim.lr", "> 0", o.lr),
            (o.schedule in ("constant", "cosine"), "optim.schedule", "'constant' or 'cosine'", o.schedule),
            (o.warmup_steps >= 0, "optim.warmup_steps", ">= 0", o.warmup_steps),
            (o.hdn_accumulation in (1, 4), "optim.hdn_accumulation", "1 or 4", o.hdn_accumulation),
            (isinstance(o.joint_people, int) and o.joint_people >= 0, "optim.joint_people", "an integer >= 0 "
             "(0: every person)", o.joint_people),
            (o.train_detector or bool(self.model.init or self.model.detector_init), "optim.train_detector",
             "true, or false with model.init or model.detector_init (a detector to keep)", o.train_detector),
            (r.steps >= 1, "run.steps", ">= 1", r.steps),
            (r.batch_size >= 1, "run.batch_size", ">= 1", r.batch_size),
            (r.device in ("auto", "cpu", "cuda"), "run.device", "'auto', 'cpu' or 'cuda'", r.device),
            (r.precision in ("auto", "bf16", "fp32"), "run.precision", "'auto', 'bf16' or 'fp32'", r.precision),
            (r.checkpoint_every >= 1, "run.checkpoint_every", ">= 1", r.checkpoint_every),
            (r.keep_checkpoints >= 1, "run.keep_checkpoints", ">= 1", r.keep_checkpoints),
            (r.log_every >= 1, "run.log_every", ">= 1", r.log_every),
            (r.progress in ("auto", "on", "off"), "run.progress", "'auto', 'on' or 'off'", r.progress),
        ]
        where = f"{self.source_path}: " if self.source_path else ""
        if isinstance(d.random_rigs, dict):
            known = {f.name for f in fields(RandomRigs)}
            unknown = sorted(set(d.random_rigs) - known)
            if unknown:
                raise ValueError(f"{where}data.random_rigs: unknown keys {unknown} (known: {sorted(known)})")
            d.random_rigs = RandomRigs(**d.random_rigs)
        if d.random_rigs is not None:
            if not isinstance(d.random_rigs, RandomRigs):
                raise ValueError(f"{where}data.random_rigs: expected a mapping, got {type(d.random_rigs).__name__}")
            if d.source != "synthetic":
                raise ValueError(f"{where}data.random_rigs: needs data.source 'synthetic', got {d.source!r}")
            d.random_rigs.check(where)
        for ok, name, expected, got in checks:
            if not ok:
                raise ValueError(f"{where}{name}: expected {expected}, got {got!r}")
        if o.hdn_accumulation > 1 and r.checkpoint_every % o.hdn_accumulation:
            raise ValueError(f"{where}run.checkpoint_every: must be a multiple of optim.hdn_accumulation "
                             f"({o.hdn_accumulation}) for an exact resume, got {r.checkpoint_every}")
        if d.source == "panoptic" and not d.panoptic_sequences:
            raise ValueError(f"{where}data.panoptic_sequences: needed for data.source 'panoptic'")
        if d.source == "synthetic" and d.poses == "mocap" and not d.mocap:
            raise ValueError(f"{where}data.mocap: a mocap folder is needed for data.poses 'mocap'")
        if d.source == "synthetic" and d.poses == "pickle" and not d.pose_file:
            raise ValueError(f"{where}data.pose_file: needed for data.poses 'pickle'")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out.pop("source_path")
        return out

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    @property
    def output_dir(self) -> Path:
        return Path(self.run.output_dir)


_SECTIONS = {"model": ModelSection, "data": DataSection, "optim": OptimSection, "run": RunSection,
             "loss": LossConfig}
_PATH_KEYS = {"model": ("init", "teacher"), "data": ("rig", "mocap", "pose_file"), "run": ("output_dir",)}


def _floats(cls: type, value: dict[str, Any], name: str, where: str) -> dict[str, Any]:
    """``value`` with the float fields of ``cls`` that YAML read as text made numbers: YAML 1.1
    reads ``1e-3`` (no dot) as a string, so ``lr: 1e-3`` or ``--set optim.lr=1e-3`` arrive as
    ``'1e-3'``."""
    hints = typing.get_type_hints(cls)
    out = dict(value)
    for key, item in value.items():
        if isinstance(item, str) and hints.get(key) in (float, Optional[float]):
            try:
                out[key] = float(item)
            except ValueError:
                raise ValueError(f"{where}: {name}.{key}: expected a number, got {item!r}") from None
    return out


def _section(cls: type, value: Any, name: str, where: str) -> Any:
    if value is None:
        return cls()
    if not isinstance(value, dict):
        raise ValueError(f"{where}: {name}: expected a mapping, got {type(value).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise ValueError(f"{where}: {name}: unknown keys {unknown} (known: {sorted(known)})")
    value = _floats(cls, value, name, where)
    try:
        return cls(**value)
    except ValueError as exc:  # LossConfig checks its values
        raise ValueError(f"{where}: {name}.{exc}") from exc


def config_from_dict(doc: dict[str, Any], where: str = "config", base: Path | None = None) -> TrainingConfig:
    """Builds a :class:`TrainingConfig`; relative paths resolve against ``base`` (a folder)."""
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: expected a mapping at the top level, got {type(doc).__name__}")
    doc = copy.deepcopy(doc)
    top = {"name", "seed", *_SECTIONS}
    unknown = sorted(set(doc) - top)
    if unknown:
        raise ValueError(f"{where}: unknown top-level keys {unknown} (known: {sorted(top)})")
    if base is not None:
        for sec, keys in _PATH_KEYS.items():
            part = doc.get(sec) or {}
            for key in keys:
                value = part.get(key)
                if isinstance(value, str) and not value.startswith("builtin:") and not Path(value).is_absolute() \
                        and not (sec == "model" and value in MODELS):
                    part[key] = str((base / value).resolve())
            if sec == "data" and part.get("panoptic_sequences"):
                part["panoptic_sequences"] = [p if Path(p).is_absolute() else str((base / p).resolve())
                                              for p in part["panoptic_sequences"]]
            if part:
                doc[sec] = part
    kwargs = {k: _section(cls, doc.get(k), k, where) for k, cls in _SECTIONS.items()}
    try:
        cfg = TrainingConfig(name=str(doc.get("name", "model")), seed=int(doc.get("seed", 0)),
                             source_path=where, **kwargs)
        build_loss_config(cfg)  # a loss key both in model.overrides and in loss raises here
        return cfg
    except TypeError as exc:
        raise ValueError(f"{where}: {exc}") from exc


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> TrainingConfig:
    """Reads a YAML training config. ``overrides`` maps dotted keys (``"run.steps"``) to values."""
    p = Path(path)
    doc = read_yaml_mapping(p, "config", "a mapping of training settings")
    for key, value in (overrides or {}).items():
        parts = key.split(".")
        node = doc
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return config_from_dict(doc, str(p), p.parent)


def _campus() -> ModelConfig:
    """Campus (docs/METHOD.md §7.1): 12 x 12 x 2 m at (3000, 4500, 1000), 17 COCO joints, 360x288 images
    letterboxed to 800x640, 200x160 heatmaps, top-5, min score 0.1."""
    return ModelConfig(space=Space((12000.0, 12000.0, 2000.0), (3000.0, 4500.0, 1000.0), (80, 80, 20)),
                       heatmap_geometry=HeatmapGeometry.letterbox((360, 288), (800, 640), (200, 160)),
                       num_joints=17, skeleton="coco17", root_joints=(11, 12), max_people=5, min_score=0.1)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def build_model_config(section: ModelSection) -> ModelConfig:
    """The :class:`ModelConfig` of a model section (preset + overrides)."""
    presets = {"panoptic": ModelConfig.panoptic, "shelf": ModelConfig.shelf, "campus": _campus}
    if section.preset == "none":
        return ModelConfig.from_dict(section.overrides)  # which drops the loss keys
    base = presets[section.preset]().to_dict()
    over = {k: v for k, v in section.overrides.items() if k not in TRAINING_ONLY_KEYS}
    if "heatmap_geometry" in over and "letterbox" in over["heatmap_geometry"]:
        lb = over.pop("heatmap_geometry")["letterbox"]
        geo = HeatmapGeometry.letterbox(tuple(lb[0]), tuple(lb[1]), tuple(lb[2]))
        over["heatmap_geometry"] = {"image_size": list(geo.image_size), "heatmap_size": list(geo.heatmap_size),
                                    "image_to_heatmap": geo.image_to_heatmap.tolist()}
    try:
        return ModelConfig.from_dict(_merge(base, over))
    except (TypeError, KeyError) as exc:
        raise ValueError(f"model.overrides: {exc}") from exc


def build_loss_config(cfg: TrainingConfig) -> LossConfig:
    """The losses a run trains with: the ``loss`` section, with the loss keys that older configs
    put in ``model.overrides`` (:data:`~fastervoxelpose.core.config.TRAINING_ONLY_KEYS`) read into it.

    Raises:
        ValueError: a key set in both places.
    """
    legacy = {k: v for k, v in cfg.model.overrides.items() if k in TRAINING_ONLY_KEYS}
    if not legacy:
        return cfg.loss
    where = f"{cfg.source_path}: " if cfg.source_path else ""
    defaults = LossConfig()
    both = sorted(k for k in legacy if getattr(cfg.loss, k) != getattr(defaults, k))
    if both:
        raise ValueError(f"{where}model.overrides: {both} are loss settings, also set in the loss section; "
                         f"keep them in loss only")
    try:
        merged = {**cfg.loss.to_dict(), **legacy}
        if isinstance(legacy.get("loss_weights"), dict):
            merged["loss_weights"] = {**cfg.loss.to_dict()["loss_weights"], **legacy["loss_weights"]}
        return LossConfig(**merged)
    except ValueError as exc:
        raise ValueError(f"{where}model.overrides.{exc}") from exc
