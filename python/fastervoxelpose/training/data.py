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

from ..cameras import CameraRig
from ..config import ModelConfig
from ..rig_formats import load_rig
from ..synthetic import (DetectorErrors, HeatmapAugmentation, HeatmapSynthesizer, PlacementRules, PosePool,
                         SceneGenerator)
from .config import DataSection

__all__ = ["DATA_DIR", "resolve_rig", "standing_coco17", "PoseSources", "load_pose_sources", "SceneDataset",
           "PanopticDataset", "collate", "build_datasets"]

log = logging.getLogger(__name__)

#: The package's data folder (rig calibrations).
DATA_DIR = Path(__file__).resolve().parents[1] / "data"
BUILTIN_RIGS = {"shelf": "shelf_rig.json", "campus": "campus_rig.json", "panoptic": "panoptic_160906_hd5.json"}


def resolve_rig(spec: str, names: Sequence[str] | None = None) -> CameraRig:
    """A rig from ``builtin:<shelf|campus|panoptic>`` or a file path (any supported format)."""
    if spec.startswith("builtin:"):
        key = spec.split(":", 1)[1]
        if key not in BUILTIN_RIGS:
            raise ValueError(f"data.rig: unknown built-in rig {key!r} (known: {sorted(BUILTIN_RIGS)})")
        return load_rig(DATA_DIR / BUILTIN_RIGS[key])
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"data.rig: {path} does not exist")
    return load_rig(path, names=names)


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
    from ..mocap import PosePrior, load_cmu_poses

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
        from ..mocap import landmarks_to_skeleton
        holdout = PosePool(landmarks_to_skeleton(np.concatenate(list(hold.values())), skeleton))
    log.info("poses: %d training (augmented from %d mocap), %d held out (%s)", len(pool.poses),
             sum(len(v) for v in train), 0 if holdout is None else len(holdout.poses), ", ".join(data.holdout_trials))
    return PoseSources(pool, holdout)


class SceneDataset(torch.utils.data.Dataset):
    """Synthetic scenes ``0 .. length-1`` of a seed as training samples (see :func:`collate`)."""

    def __init__(self, poses: PosePool, rig: CameraRig, model: ModelConfig, data: DataSection, seed: int,
                 length: int, noise: bool | None = None) -> None:
        self.rig, self.length, self.max_people = rig, int(length), data.max_people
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
        return {"heatmaps": self.synth.render(scene), "poses": poses, "visibility": vis, "num_people": n,
                "index": int(index)}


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


def collate(items: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """Stacks samples: heatmaps ``(B, V, H, W, J)``, poses ``(B, M, J, 3)``, visibility
    ``(B, M, J)``, num_people ``(B,)``, index ``(B,)``."""
    return {"heatmaps": torch.from_numpy(np.stack([it["heatmaps"] for it in items])),
            "poses": torch.from_numpy(np.stack([it["poses"] for it in items])),
            "visibility": torch.from_numpy(np.stack([it["visibility"] for it in items])),
            "num_people": torch.as_tensor([it["num_people"] for it in items], dtype=torch.long),
            "index": torch.as_tensor([it["index"] for it in items], dtype=torch.long)}


def build_datasets(data: DataSection, model: ModelConfig, seed: int, train_length: int, val_seed: int,
                   val_length: int) -> tuple[torch.utils.data.Dataset, torch.utils.data.Dataset | None, CameraRig]:
    """The training dataset, the validation dataset (held-out poses and another seed, or None
    when ``val_length`` is 0) and the rig."""
    if data.source == "panoptic":
        train = PanopticDataset(data.panoptic_sequences, data.rig_names, model, data, seed, train_length)
        return train, None, train.rig
    rig = resolve_rig(data.rig, data.rig_names)
    sources = load_pose_sources(data, model.skeleton)
    train_ds = SceneDataset(sources.train, rig, model, data, seed, train_length)
    val = None
    if val_length > 0:
        val = SceneDataset(sources.holdout or sources.train, rig, model, data, val_seed, val_length)
    return train_ds, val, rig
