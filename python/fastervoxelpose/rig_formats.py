"""Reading camera rigs from the formats people have. Every reader returns a :class:`CameraRig`
in the project's convention (``x_cam = R (X - centre)``, world mm, z up)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from .cameras import Camera, CameraRig

#: Panoptic (y-down, cm) -> ours (z-up, mm): X_ours = 10 * PANOPTIC_TO_Z_UP.T @ X_panoptic,
#: i.e. (x, y, z) -> 10 (x, z, -y); rotations become R_panoptic @ PANOPTIC_TO_Z_UP.
PANOPTIC_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def load_panoptic(path: str | Path, names: Sequence[str]) -> CameraRig:
    """CMU Panoptic calibration JSON (``{"cameras": [{"name", "K", "distCoef", "R", "t", ...}]}``,
    y-down, cm), cameras selected and ordered by ``names`` (e.g. ``["00_03", "00_06"]``)."""
    doc = json.loads(Path(path).read_text())
    by_name = {c.get("name"): c for c in doc.get("cameras", [])}
    cameras = []
    for name in names:
        if name not in by_name:
            raise ValueError(f"{path}: no camera named {name!r}; HD cameras are "
                             f"{sorted(n for n in by_name if str(n).startswith('00_'))}")
        c = by_name[name]
        R_pan = np.asarray(c["R"], dtype=np.float64)
        t_pan = np.asarray(c["t"], dtype=np.float64).reshape(3)
        centre = 10.0 * PANOPTIC_TO_Z_UP.T @ (-R_pan.T @ t_pan)
        size = tuple(c["resolution"]) if "resolution" in c else None
        cameras.append(Camera.from_rotation_centre(R_pan @ PANOPTIC_TO_Z_UP, centre, np.asarray(c["K"]),
                                                   np.asarray(c["distCoef"]).ravel(), image_size=size, name=name))
    return CameraRig(tuple(cameras))


def load_voxelpose_json(path: str | Path, image_size: tuple[int, int] | None = None,
                        sequence: str | None = None) -> CameraRig:
    """The VoxelPose / Faster VoxelPose camera JSON: Shelf/Campus style ``{"0": cam, "1": cam}`` or
    the demo style ``{sequence: [cam, ...]}``; each camera has ``R`` (world->camera), ``T`` (the
    camera centre in world mm), ``fx fy cx cy``, ``k`` (k1 k2 k3) and ``p`` (p1 p2)."""
    doc = json.loads(Path(path).read_text())
    if all(isinstance(v, list) for v in doc.values()):
        if sequence is None:
            if len(doc) != 1:
                raise ValueError(f"{path}: holds sequences {list(doc)}; pass sequence=")
            sequence = next(iter(doc))
        entries = list(enumerate(doc[sequence]))
    else:
        entries = sorted(((int(k), v) for k, v in doc.items()), key=lambda kv: kv[0])
    cameras = []
    for key, c in entries:
        missing = {"R", "T", "fx", "fy", "cx", "cy"} - set(c)
        if missing:
            raise ValueError(f"{path}: camera {key} lacks fields {sorted(missing)}")
        k = np.asarray(c.get("k", [0, 0, 0]), dtype=np.float64).ravel()
        p = np.asarray(c.get("p", [0, 0]), dtype=np.float64).ravel()
        K = np.array([[c["fx"], 0.0, c["cx"]], [0.0, c["fy"], c["cy"]], [0.0, 0.0, 1.0]])
        cameras.append(Camera.from_rotation_centre(np.asarray(c["R"]), np.asarray(c["T"]).ravel(), K,
                                                   [k[0], k[1], p[0], p[1], k[2]], image_size=image_size,
                                                   name=str(key)))
    return CameraRig(tuple(cameras))
