"""CMU Panoptic sequences: ``hdPose3d_stage1_coco19/body3DScene_*.json`` + the sequence
calibration; images (``hdImgs/00_NN/00_NN_XXXXXXXX.jpg``) are optional.

Ground truth is converted to our world (mm, z up): ``X = 10 (x, z, -y)`` of the Panoptic point
(:func:`panoptic_to_world_mm`); ``panoptic15`` keeps the first 15 of ``joints19``. As the reference
does, bodies whose root (joint 2) confidence is <= 0.1 are skipped and frames with no body left
are skipped; visibility is ``max(conf, 0)``.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..core.geometry import HeatmapGeometry
from ..rigs.formats import PANOPTIC_TO_Z_UP, load_panoptic
from .frame import Frame, heatmaps_from_poses

log = logging.getLogger(__name__)

#: The reference's five HD cameras (Faster VoxelPose order).
DEFAULT_CAMERAS = ("00_03", "00_06", "00_12", "00_13", "00_23")


def panoptic_to_world_mm(points_cm: np.ndarray) -> np.ndarray:
    """Panoptic points ``(..., 3)`` (cm, y down) -> ours (mm, z up): ``10 (x, z, -y)``."""
    return 10.0 * np.asarray(points_cm, dtype=np.float64) @ PANOPTIC_TO_Z_UP


class PanopticSequence:
    """One Panoptic sequence folder. ``frames`` are the annotation frame numbers kept (every
    ``interval``-th file, as the reference samples train 3 / val 12); ``len`` and indexing give
    :class:`Frame` objects with ``panoptic15`` (or ``panoptic19``) poses."""

    def __init__(self, root: str | Path, cameras: Sequence[str] = DEFAULT_CAMERAS,
                 calibration: str | Path | None = None, joints: int = 15, interval: int = 1,
                 min_root_confidence: float = 0.1, require_images: bool = False) -> None:
        self.root = Path(root)
        if joints not in (15, 19):
            raise ValueError(f"joints: expected 15 or 19, got {joints}")
        if calibration is None:
            found = sorted(self.root.glob("calibration_*.json"))
            if not found:
                raise ValueError(f"{self.root}: no calibration_*.json; pass calibration=")
            calibration = found[0]
        self.rig = load_panoptic(calibration, list(cameras))
        self.joints = joints
        self.skeleton = "panoptic15" if joints == 15 else "panoptic19"
        self.min_root_confidence = min_root_confidence
        files = sorted((self.root / "hdPose3d_stage1_coco19").glob("body3DScene_*.json"))
        if not files:
            raise ValueError(f"{self.root}: no hdPose3d_stage1_coco19/body3DScene_*.json")
        files = files[::interval]
        kept = []
        for f in files:
            if require_images and not all(Path(p).exists() for p in self.image_paths(self._number(f))):
                log.warning("%s: a view image is missing, frame skipped", f.name)
                continue
            kept.append(f)
        self._files = kept
        self.frames = tuple(self._number(f) for f in kept)

    @staticmethod
    def _number(path: Path) -> int:
        m = re.search(r"body3DScene_(\d+)\.json$", path.name)
        if m is None:
            raise ValueError(f"{path}: expected a name body3DScene_<frame>.json")
        return int(m.group(1))

    def image_paths(self, frame: int) -> tuple[str, ...]:
        return tuple(str(self.root / "hdImgs" / n / f"{n}_{frame:08d}.jpg") for n in self.rig.names)

    def __len__(self) -> int:
        return len(self._files)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            frame = self[i]
            if frame.poses_mm.shape[0]:
                yield frame

    def read_bodies(self, path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One annotation file -> poses ``(P, J, 3)`` mm z up, visibility ``(P, J)``, ids ``(P,)``."""
        try:
            doc = json.loads(Path(path).read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from exc
        if "bodies" not in doc:
            raise ValueError(f"{path}: lacks field 'bodies'")
        poses, vis, ids = [], [], []
        for i, body in enumerate(doc["bodies"]):
            if "joints19" not in body:
                raise ValueError(f"{path}: bodies[{i}] lacks field 'joints19'")
            j = np.asarray(body["joints19"], dtype=np.float64)
            if j.size != 76:
                raise ValueError(f"{path}: bodies[{i}].joints19: expected 76 values (19 x 4), got {j.size}")
            j = j.reshape(19, 4)
            if j[2, 3] <= self.min_root_confidence:
                continue
            poses.append(panoptic_to_world_mm(j[: self.joints, :3]))
            vis.append(np.maximum(j[: self.joints, 3], 0.0))
            ids.append(int(body.get("id", i)))
        J = self.joints
        return (np.stack(poses) if poses else np.zeros((0, J, 3)), np.stack(vis) if vis else np.zeros((0, J)),
                np.asarray(ids, dtype=np.int64))

    def __getitem__(self, index: int) -> Frame:
        path = self._files[index]
        poses, vis, ids = self.read_bodies(path)
        number = self._number(path)
        return Frame(number, poses, vis, ids, self.skeleton, self.image_paths(number))

    def heatmaps(self, frame: Frame, geometries: Sequence[HeatmapGeometry] | None = None,
                 sigma: float = 3.0, min_visibility: float = 0.1) -> np.ndarray:
        """``(V, H, W, J)`` heatmaps of the projected ground truth (default geometry: the
        reference's 1920x1080 -> 960x512 letterbox, 240x128 heatmaps)."""
        if geometries is None:
            geometries = [HeatmapGeometry.letterbox(c.image_size or (1920, 1080), (960, 512), (240, 128))
                          for c in self.rig]
        return heatmaps_from_poses(frame.poses_mm, self.rig, geometries, frame.visibility, sigma, min_visibility)
