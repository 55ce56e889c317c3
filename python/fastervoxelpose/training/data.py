"""Training and validation samples: rigs, pose sources and map-style datasets.

Sample ``i`` of a dataset is a pure function of the config's seeds and ``i`` (scene ``i`` of the
seeded :class:`~fastervoxelpose.synthetic.SceneGenerator`, its heatmaps from its own generator),
so a resumed run sees exactly the batches the killed run would have seen, whatever the number
of loader workers.
"""

from __future__ import annotations

import logging
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from ..core.cameras import Camera, CameraRig
from ..core.config import ModelConfig
from ..core.geometry import HeatmapGeometry
from ..core.space import Space
from ..core.validation import argument_names
from ..datasets.synthetic import (DetectorErrors, HeatmapAugmentation, HeatmapSynthesizer, PlacementRules, PosePool,
                                  SceneGenerator)
from ..models import FasterVoxelPose
from ..rigs.formats import load_rig
from .config import DataSection, RandomRigs, TrainingConfig, build_model_config

__all__ = ["standing_coco17", "PoseSources", "load_pose_sources", "SceneDataset",
           "PanopticDataset", "RigSetup", "random_rig", "RandomRigDataset", "collate",
           "build_datasets", "heldout_scenes"]

log = logging.getLogger(__name__)

#: The package's data folder (rig calibrations).
def standing_coco17() -> np.ndarray:
    """``(1, 17, 3)`` one upright COCO-17 person (mm, feet on the floor), needing no data."""
    z = np.array([1600, 1650, 1650, 1620, 1620, 1450, 1450, 1150, 1150, 900, 900, 950, 950, 500, 500, 80, 80.0])
    x = np.array([0, -30, 30, -80, 80, -180, 180, -220, 220, -230, 230, -100, 100, -110, 110, -110, 110.0])
    y = np.array([60, 50, 50, 0, 0, 0, 0, 20, 20, 60, 60, 0, 0, 30, 30, -20, -20.0])
    return np.stack([x, y, z], axis=1)[None]


@dataclass
class PoseSources:
    """``train``: the augmented training pool; ``holdout``: poses of the held-out trials (the
    validation / evaluation people), or None when there are none."""

    train: PosePool
    holdout: PosePool | None


def load_pose_sources(data: DataSection, skeleton: str) -> PoseSources:
    """The training pool and the held-out poses of a data section."""
    if data.poses == "standing":
        if skeleton != "coco17":
            raise ValueError(f"data.poses: 'standing' is COCO-17 only, the model is {skeleton!r}")
        return PoseSources(PosePool(standing_coco17()), None)
    if data.poses == "pickle":
        path = Path(str(data.pose_file))
        if not path.exists():
            raise FileNotFoundError(f"data.pose_file: {path} does not exist")
        with open(path, "rb") as f:
            items = pickle.load(f)
        try:
            poses = np.stack([np.asarray(it["pose"], dtype=np.float64)[:, :3] for it in items])
        except (KeyError, TypeError, IndexError) as exc:
            raise ValueError(f"data.pose_file: {path}: expected a list of {{'pose': (J, 3)}} ({exc})") from exc
        return PoseSources(PosePool(poses), None)
    from ..datasets.mocap import PosePrior, load_cmu_poses

    folder = Path(str(data.mocap))
    if not folder.exists():
        raise FileNotFoundError(f"data.mocap: {folder} does not exist")
    trials = load_cmu_poses(folder)
    hold = {k: v for k, v in trials.items() if Path(k).stem in set(data.holdout_trials)}
    missing = sorted(set(data.holdout_trials) - {Path(k).stem for k in hold})
    if missing:
        raise ValueError(f"data.holdout_trials: {missing} not found in {folder}")
    train = [v for k, v in trials.items() if k not in hold]
    if not train:
        raise ValueError(f"data.holdout_trials: holds every trial of {folder}; nothing left to train on")
    prior = PosePrior(np.concatenate(train))
    pool = PosePool(prior.augmented_pool(data.pool_size, data.pool_seed, skeleton))
    holdout = None
    if hold:
        from ..datasets.mocap import landmarks_to_skeleton
        holdout = PosePool(landmarks_to_skeleton(np.concatenate(list(hold.values())), skeleton))
    log.info("poses: %d training (augmented from %d mocap), %d held out (%s)", len(pool.poses),
             sum(len(v) for v in train), 0 if holdout is None else len(holdout.poses), ", ".join(data.holdout_trials))
    return PoseSources(pool, holdout)


class SceneDataset(torch.utils.data.Dataset):
    """Synthetic scenes ``0 .. length-1`` of a seed as training samples (see :func:`collate`).
    With ``keypoints``, a sample also holds the 2D people the heatmaps were drawn from
    (:meth:`~fastervoxelpose.datasets.synthetic.HeatmapSynthesizer.render_with_keypoints`), padded
    to one count per view: ``"keypoint_pixels"`` ``(V, P, J, 2)`` (NaN: none) and
    ``"keypoint_scores"`` ``(V, P, J)``."""

    def __init__(self, poses: PosePool, rig: CameraRig, model: ModelConfig, data: DataSection, seed: int,
                 length: int, noise: bool | None = None, keypoints: bool = False) -> None:
        self.rig, self.length, self.max_people, self.keypoints = rig, int(length), data.max_people, keypoints
        self.generator = SceneGenerator(poses, rig, model.space, skeleton=model.skeleton,
                                        rules=PlacementRules(max_people=data.max_people), seed=seed)
        noisy = data.detector_noise if noise is None else noise
        self.synth = HeatmapSynthesizer(rig, [model.heatmap_geometry] * len(rig), skeleton=model.skeleton,
                                        sigma=data.heatmap_sigma,
                                        augment=HeatmapAugmentation() if noisy else None,
                                        errors=DetectorErrors() if noisy else None,
                                        false_positive_poses=poses if (noisy and data.false_positives) else None)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, Any]:
        scene = self.generator.scene(int(index))
        n = min(scene.num_people, self.max_people)
        j = scene.poses_mm.shape[1]
        poses = np.zeros((self.max_people, j, 3), np.float32)
        poses[:n] = scene.poses_mm[:n]
        vis = np.zeros((self.max_people, j), np.float32)
        vis[:n] = 1.0
        if not self.keypoints:
            return {"heatmaps": self.synth.render(scene), "poses": poses, "visibility": vis, "num_people": n,
                    "index": int(index)}
        heatmaps, people = self.synth.render_with_keypoints(scene)
        count = max([len(p) for p, _ in people] + [1])
        pixels = np.full((len(people), count, j, 2), np.nan)
        scores = np.zeros((len(people), count, j))
        for v, (p, s) in enumerate(people):
            pixels[v, :len(p)], scores[v, :len(p)] = p, s
        return {"heatmaps": heatmaps, "poses": poses, "visibility": vis, "num_people": n, "index": int(index),
                "keypoint_pixels": pixels, "keypoint_scores": scores}


@dataclass(frozen=True)
class RigSetup:
    """What one randomised step trains on: the ``rig``, its capture ``space`` and the heatmap
    ``geometry`` of its views; ``key`` identifies the draw (seed, step)."""

    rig: CameraRig
    space: Space
    geometry: HeatmapGeometry
    key: tuple[int, int]

    def model_config(self, base: ModelConfig) -> ModelConfig:
        """``base`` pointed at this setup's space and heatmap geometry."""
        import dataclasses
        return dataclasses.replace(base, space=self.space, heatmap_geometry=self.geometry)


def _look_at(centre: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """World->camera rotation of a camera at ``centre`` looking at ``target`` (image y down,
    world z up), rolled by ``roll`` radians about the optical axis."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    if np.linalg.norm(x) < 1e-6:  # looking straight down or up
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    c, s = np.cos(roll), np.sin(roll)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ R


def random_rig(spec: RandomRigs, base: Space, rng: np.random.Generator, key: tuple[int, int] = (0, 0)) -> RigSetup:
    """One random rig and space (see :class:`~fastervoxelpose.training.config.RandomRigs`) at
    the voxel spacing of ``base``."""
    def draw(bounds: Sequence[float]) -> float:
        return float(rng.uniform(float(bounds[0]), float(bounds[1])))

    spacing = base.spacing_mm
    lo, hi = (int(v) // 4 for v in spec.space_voxels_xy)
    nx, ny = (4 * int(rng.integers(lo, hi + 1)) for _ in range(2))
    nz = int(base.voxels[2])
    centre = np.array([*rng.uniform(-spec.space_center_jitter_mm, spec.space_center_jitter_mm, 2),
                       draw(spec.space_center_z_mm)])
    space = Space(((nx - 1) * spacing[0], (ny - 1) * spacing[1], (nz - 1) * spacing[2]), tuple(centre), (nx, ny, nz))
    image = tuple(int(v) for v in spec.image_sizes[int(rng.integers(len(spec.image_sizes)))])
    hm = tuple(int(v) for v in spec.heatmap_sizes[int(rng.integers(len(spec.heatmap_sizes)))])
    geometry = HeatmapGeometry.letterbox(image, heatmap_size=hm)  # type: ignore[arg-type]
    n = int(rng.integers(spec.cameras[0], spec.cameras[1] + 1))
    half = 0.5 * (space.size_mm[0] + space.size_mm[1]) / 2
    phase = rng.uniform(0, 2 * np.pi)
    azimuths = phase + 2 * np.pi * np.arange(n) / n + rng.normal(0, 0.35 * np.pi / n, n)
    w, h = image
    cameras = []
    for k in range(n):
        r = draw(spec.radius) * half
        pos = centre[:2] + r * np.array([np.cos(azimuths[k]), np.sin(azimuths[k])])
        cam_centre = np.array([pos[0], pos[1], draw(spec.height_mm)])
        jitter = rng.uniform(-1, 1, 2) * spec.look_at_jitter * np.array(space.size_mm[:2]) / 2
        target = np.array([centre[0] + jitter[0], centre[1] + jitter[1], draw(spec.look_at_height_mm)])
        if np.linalg.norm(target[:2] - cam_centre[:2]) < 300.0:  # nearly overhead: look at the centre
            target[:2] = centre[:2]
        R = _look_at(cam_centre, target, np.radians(rng.normal(0, spec.roll_deg)))
        fx = (w / 2) / np.tan(np.radians(draw(spec.fov_deg)) / 2)
        fy = fx * (1 + rng.normal(0, 0.003))
        cx, cy = w / 2 + rng.normal(0, 0.01 * w), h / 2 + rng.normal(0, 0.01 * h)
        dist = [draw(spec.k1), draw(spec.k2), rng.normal(0, 5e-4), rng.normal(0, 5e-4), 0.0]
        cameras.append(Camera(R=R, centre=cam_centre, fx=fx, fy=fy, cx=cx, cy=cy, dist=np.asarray(dist),
                              image_size=(w, h), name=f"cam{k}"))
    return RigSetup(CameraRig(tuple(cameras)), space, geometry, key)


class RandomRigDataset(torch.utils.data.Dataset):
    """Synthetic scenes on randomised rigs: samples ``[s * group, (s + 1) * group)`` share the
    rig of step ``s`` (``group``: the global batch size), drawn from ``(seed, s)`` alone, so all
    ranks of a distributed run and a resumed run see the same rigs. Each sample carries its
    :class:`RigSetup` under ``"setup"``."""

    def __init__(self, poses: PosePool, model: ModelConfig, data: DataSection, seed: int, length: int,
                 group: int, noise: bool | None = None) -> None:
        assert data.random_rigs is not None
        self.spec, self.poses, self.model, self.data = data.random_rigs, poses, model, data
        self.seed, self.length, self.group, self.max_people = int(seed), int(length), int(group), data.max_people
        self.noisy = data.detector_noise if noise is None else noise
        self._cached: tuple[int, RigSetup, SceneDataset] | None = None

    def __len__(self) -> int:
        return self.length

    def setup(self, step: int) -> RigSetup:
        """The rig, space and geometry of step ``step``."""
        return random_rig(self.spec, self.model.space, np.random.default_rng([self.seed, 0x716, int(step)]),
                          (self.seed, int(step)))

    def _scenes(self, step: int) -> tuple[RigSetup, SceneDataset]:
        if self._cached is None or self._cached[0] != step:
            setup = self.setup(step)
            scenes = SceneDataset(self.poses, setup.rig, setup.model_config(self.model), self.data, self.seed,
                                  self.length, noise=self.noisy)
            self._cached = (step, setup, scenes)
        return self._cached[1], self._cached[2]

    def __getitem__(self, index: int) -> dict[str, Any]:
        setup, scenes = self._scenes(int(index) // self.group)
        return {**scenes[int(index)], "setup": setup}


class PanopticDataset(torch.utils.data.Dataset):
    """Panoptic frames (ground-truth heatmaps of the model's geometry), visited in a seeded
    permutation: sample ``i`` is frame ``perm[i % N]`` of epoch ``i // N``."""

    def __init__(self, folders: Sequence[str], names: Sequence[str] | None, model: ModelConfig, data: DataSection,
                 seed: int, length: int) -> None:
        from ..datasets import PanopticSequence
        from ..datasets.panoptic import DEFAULT_CAMERAS

        self.sequences = [PanopticSequence(f, cameras=names or DEFAULT_CAMERAS, joints=model.num_joints,
                                           interval=data.panoptic_interval) for f in folders]
        self.items = [(s, i) for s, seq in enumerate(self.sequences) for i in range(len(seq))]
        if not self.items:
            raise ValueError(f"data.panoptic_sequences: no annotated frames in {list(folders)}")
        self.rig = self.sequences[0].rig
        self.model, self.data, self.seed, self.length = model, data, seed, int(length)
        self.max_people = data.max_people

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, Any]:
        n_items = len(self.items)
        epoch, k = divmod(int(index), n_items)
        perm = np.random.default_rng([self.seed, epoch]).permutation(n_items)
        s, i = self.items[perm[k]]
        seq = self.sequences[s]
        frame = seq[i]
        geo = [self.model.heatmap_geometry] * len(seq.rig)
        hm = seq.heatmaps(frame, geo, sigma=self.data.heatmap_sigma)
        n = min(len(frame.poses_mm), self.max_people)
        j = self.model.num_joints
        poses = np.zeros((self.max_people, j, 3), np.float32)
        vis = np.zeros((self.max_people, j), np.float32)
        poses[:n], vis[:n] = frame.poses_mm[:n], frame.visibility[:n]
        return {"heatmaps": hm, "poses": poses, "visibility": vis, "num_people": n, "index": int(index)}


def collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stacks samples: heatmaps ``(B, V, H, W, J)``, poses ``(B, M, J, 3)``, visibility
    ``(B, M, J)``, num_people ``(B,)``, index ``(B,)``; and ``setup`` (a :class:`RigSetup`) for
    randomised-rig samples, which must all share it."""
    out: dict[str, Any] = {}
    if "setup" in items[0]:
        keys = {it["setup"].key for it in items}
        if len(keys) != 1:
            raise ValueError(f"collate: a batch must share one random rig, got the rigs of steps {sorted(keys)}")
        out["setup"] = items[0]["setup"]
    return out | {"heatmaps": torch.from_numpy(np.stack([it["heatmaps"] for it in items])),
            "poses": torch.from_numpy(np.stack([it["poses"] for it in items])),
            "visibility": torch.from_numpy(np.stack([it["visibility"] for it in items])),
            "num_people": torch.as_tensor([it["num_people"] for it in items], dtype=torch.long),
            "index": torch.as_tensor([it["index"] for it in items], dtype=torch.long)}


def build_datasets(data: DataSection, model: ModelConfig, seed: int, train_length: int, val_seed: int,
                   val_length: int, group: int = 1
                   ) -> tuple[torch.utils.data.Dataset, torch.utils.data.Dataset | None, CameraRig]:
    """The training dataset, the validation dataset (held-out poses and another seed, or None
    when ``val_length`` is 0) and the rig (with ``data.random_rigs``: the validation rig;
    ``group`` is then the global batch size, the samples that share a rig)."""
    if data.source == "panoptic":
        train = PanopticDataset(data.panoptic_sequences, data.rig_names, model, data, seed, train_length)
        return train, None, train.rig
    with argument_names({"path": "data.rig"}):
        rig = load_rig(data.rig, data.rig_names)
    sources = load_pose_sources(data, model.skeleton)
    train_ds: torch.utils.data.Dataset
    if data.random_rigs is not None:
        train_ds = RandomRigDataset(sources.train, model, data, seed, train_length, group)
    else:
        train_ds = SceneDataset(sources.train, rig, model, data, seed, train_length)
    val = None
    if val_length > 0:
        val = SceneDataset(sources.holdout or sources.train, rig, model, data, val_seed, val_length)
    return train_ds, val, rig


def heldout_scenes(model: FasterVoxelPose, tcfg: TrainingConfig, scenes: int, seed: int, clean: bool = False,
                   adapt: bool = False, keypoints: bool = False) -> tuple[CameraRig, SceneDataset]:
    """The rig and the held-out synthetic scenes of training config ``tcfg`` for ``model``
    (``fastervoxelpose eval --data synthetic``): people from the held-out mocap trials, detector
    noise unless ``clean``, each sample with its 2D people with ``keypoints`` (:class:`SceneDataset`);
    with ``adapt``, the model is first pointed at the config's capture space and heatmap geometry
    (:meth:`~fastervoxelpose.models.FasterVoxelPose.adapt`)."""
    with argument_names({"path": "data.rig"}):
        rig = load_rig(tcfg.data.rig, tcfg.data.rig_names)
    if adapt:
        target = build_model_config(tcfg.model)
        model.adapt(target.space, target.heatmap_geometry, regrid=True)
    sources = load_pose_sources(tcfg.data, model.config.skeleton)
    return rig, SceneDataset(sources.holdout or sources.train, rig, model.config, tcfg.data, seed, scenes,
                             noise=not clean, keypoints=keypoints)
