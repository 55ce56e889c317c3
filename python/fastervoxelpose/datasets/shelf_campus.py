"""Shelf and Campus: ``actorsGT.mat`` (metres) + the VoxelPose calibration JSON + the 2D
prediction pickle. Ground truth is ``shelf14`` in world mm (z up); detections are COCO-17."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..core.geometry import HeatmapGeometry
from ..io.keypoints import heatmaps_from_keypoints, read_voxelpose_predictions
from ..rigs.formats import load_voxelpose_json
from .frame import Frame, heatmaps_from_poses


@dataclass(frozen=True)
class DatasetSpec:
    """Original image size (W, H), the reference's network input size, cameras, test frames."""

    image_size: tuple[int, int]
    input_size: tuple[int, int]
    cameras: int
    test_frames: tuple[int, ...]


SPECS = {
    "shelf": DatasetSpec((1032, 776), (800, 608), 5, tuple(range(300, 601))),
    "campus": DatasetSpec((360, 288), (800, 640), 3, tuple(range(350, 471)) + tuple(range(650, 751))),
}


def read_actors_gt(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``actorsGT.mat`` -> ``poses_mm`` ``(A, F, 14, 3)`` (NaN where the actor is absent),
    ``present`` ``(A, F)`` and ``pixels`` ``(A, F, V, 14, 2)`` (the file's 2D ground truth)."""
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        mat = loadmat(str(path))
    except (OSError, ValueError, MatReadError) as exc:
        raise ValueError(f"{path}: not a readable .mat file ({exc})") from exc
    for key in ("actor3D", "actor2D"):
        if key not in mat:
            raise ValueError(f"{path}: lacks field {key!r}")
    a3, a2 = mat["actor3D"][0], mat["actor2D"][0]
    A, F = len(a3), len(a3[0])
    V = len(a2[0][0][0][0])
    poses = np.full((A, F, 14, 3), np.nan)
    pixels = np.full((A, F, V, 14, 2), np.nan)
    present = np.zeros((A, F), dtype=bool)
    for a in range(A):
        for f in range(F):
            p = np.asarray(a3[a][f][0], dtype=np.float64)
            if p.size == 0:
                continue
            if p.shape != (14, 3):
                raise ValueError(f"{path}: actor3D[{a}][{f}]: expected 14 x 3 or empty, got {p.shape}")
            poses[a, f] = 1000.0 * p
            present[a, f] = True
            for v in range(V):
                q = np.asarray(a2[a][f][0][0][v], dtype=np.float64)
                if q.shape == (14, 2):
                    pixels[a, f, v] = q
    return poses, present, pixels


class ShelfCampus:
    """Shelf or Campus frames (``dataset`` = "shelf" | "campus"). Index ``i`` is the frame index of
    ``actorsGT.mat`` (equal to the image index in the full files; ``frames`` restricts it, e.g.
    to ``SPECS[dataset].test_frames``). Detections come from the prediction pickle, keyed by the
    same frame index."""

    def __init__(self, actors_gt: str | Path, calibration: str | Path, dataset: str = "shelf",
                 predictions: str | Path | None = None, frames: Sequence[int] | None = None,
                 num_actors: int | None = None) -> None:
        if dataset not in SPECS:
            raise ValueError(f"dataset: expected 'shelf' or 'campus', got {dataset!r}")
        self.dataset = dataset
        self.spec = SPECS[dataset]
        self.rig = load_voxelpose_json(calibration, image_size=self.spec.image_size)
        self.poses_mm, self.present, self.pixels_gt = read_actors_gt(actors_gt)
        if num_actors is not None:
            self.poses_mm, self.present = self.poses_mm[:num_actors], self.present[:num_actors]
            self.pixels_gt = self.pixels_gt[:num_actors]
        if self.pixels_gt.shape[2] != len(self.rig):
            raise ValueError(f"{actors_gt}: actor2D has {self.pixels_gt.shape[2]} views, the calibration "
                             f"{calibration} has {len(self.rig)} cameras")
        n = self.poses_mm.shape[1]
        self.frames = tuple(frames) if frames is not None else tuple(range(n))
        bad = [f for f in self.frames if not 0 <= f < n]
        if bad:
            raise ValueError(f"frames: {bad[:5]} are outside the {n} frames of {actors_gt}")
        self.predictions = read_voxelpose_predictions(predictions) if predictions is not None else None

    def geometries(self, heatmap_size: tuple[int, int] | None = None) -> list[HeatmapGeometry]:
        """The reference's letterbox to the network input and stride-4 heatmaps."""
        wi, hi = self.spec.input_size
        size = heatmap_size or (wi // 4, hi // 4)
        return [HeatmapGeometry.letterbox(self.spec.image_size, (wi, hi), size) for _ in self.rig]

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[Frame]:
        return (self[i] for i in range(len(self)))

    def __getitem__(self, index: int) -> Frame:
        f = self.frames[index]
        actors = np.flatnonzero(self.present[:, f])
        poses = self.poses_mm[actors, f]
        detections = None
        if self.predictions is not None:
            detections = tuple(self.predictions.get((v, f), np.zeros((0, 17, 3))) for v in range(len(self.rig)))
        return Frame(f, poses, np.ones(poses.shape[:2]), actors, "shelf14", detections=detections)

    def heatmaps_from_ground_truth(self, frame: Frame, sigma: float = 3.0) -> np.ndarray:
        """``(V, H, W, 14)`` heatmaps of the projected ``shelf14`` ground truth."""
        return heatmaps_from_poses(frame.poses_mm, self.rig, self.geometries(), frame.visibility, sigma)

    def heatmaps_from_detections(self, frame: Frame, sigma: float = 3.0, use_scores: bool = False) -> np.ndarray:
        """``(V, H, W, 17)`` COCO-17 heatmaps of the frame's detections (amplitude 1 as Faster
        VoxelPose, or the score as VoxelPose with ``use_scores``)."""
        if frame.detections is None:
            raise ValueError("frame has no detections: pass predictions= to ShelfCampus")
        return heatmaps_from_keypoints(frame.detections, self.geometries(), "coco17", "coco17", sigma, use_scores)
