"""C3D (biomechanics marker files, through ezc3d): all tracks in one file, one subject per track.

Markers are labelled ``"<subject>:<marker>"`` (``P0:RHip``: Vicon's subject-prefix convention, with
``SUBJECTS:NAMES`` / ``SUBJECTS:LABEL_PREFIXES`` filled in), in the rig's world axes (z up) and
millimetres (``POINT:UNITS = mm``), at ``POINT:RATE`` = fps. The frames run from the first frame of
any track to the last (``TRIAL:ACTUAL_START_FIELD`` holds the first source frame + 1); a marker
missing in a frame is NaN with residual -1 (C3D's "invalid point"). The per-joint confidence is
an analog channel per marker, ``"<subject>:<marker>:confidence"``, at the point rate.

Needs ``ezc3d`` (``pip install 'fastervoxelpose[export]'``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..tracking.trajectories import Trajectory
from .markers import marker_set

__all__ = ["write_c3d", "subject_name"]


def subject_name(trajectory: Trajectory) -> str:
    """The subject of a track in C3D labels and the export file names: ``P<id>``."""
    return f"P{trajectory.id}"


def _ezc3d() -> object:
    try:
        import ezc3d  # type: ignore[import-not-found]
    except ImportError:
        raise ValueError("--export c3d: needs ezc3d, which is not installed (pip install ezc3d, or "
                         "pip install 'fastervoxelpose[export]')") from None
    return ezc3d


def write_c3d(path: str | Path, trajectories: Sequence[Trajectory], fps: float) -> Path:
    """Writes ``trajectories`` to one C3D file (temporary name, then renamed). Returns the path.

    Raises:
        ValueError: no trajectories, ``fps`` not positive, or ezc3d missing.
    """
    if not trajectories:
        raise ValueError("trajectories: nothing to write (no tracked person)")
    if not fps > 0:
        raise ValueError(f"fps: expected > 0, got {fps}")
    ezc3d = _ezc3d()
    path = Path(path)
    first = min(int(t.frames[0]) for t in trajectories)
    end = max(int(t.frames[-1]) for t in trajectories) + 1
    labels: list[str] = []
    blocks, conf_blocks = [], []
    for t in trajectories:
        markers = marker_set(t)
        labels += [f"{subject_name(t)}:{n}" for n in markers.names]
        xyz = np.full((end - first, len(markers.names), 3), np.nan)
        conf = np.zeros((end - first, len(markers.names)))
        rows = t.frames - first
        xyz[rows] = markers.positions
        conf[rows] = markers.confidence
        blocks.append(xyz)
        conf_blocks.append(conf)
    xyz = np.concatenate(blocks, axis=1)          # (T, N, 3)
    conf = np.concatenate(conf_blocks, axis=1)    # (T, N)
    missing = ~np.all(np.isfinite(xyz), axis=-1)
    c = ezc3d.c3d()  # type: ignore[attr-defined]
    c["parameters"]["POINT"]["RATE"]["value"] = [float(fps)]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    points = np.ones((4, len(labels), end - first))
    points[:3] = np.where(missing[..., None], np.nan, xyz).transpose(2, 1, 0)
    c["data"]["points"] = points
    c["data"]["meta_points"] = {"residuals": np.where(missing, -1.0, 0.0).T[None],
                                "camera_masks": np.zeros((7, len(labels), end - first), dtype=bool)}
    c["parameters"]["ANALOG"]["RATE"]["value"] = [float(fps)]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = tuple(f"{label}:confidence" for label in labels)
    c["parameters"]["ANALOG"]["UNITS"]["value"] = tuple("1" for _ in labels)
    c["data"]["analogs"] = conf.T[None].astype(np.float64)
    names = tuple(subject_name(t) for t in trajectories)
    c.add_parameter("SUBJECTS", "NAMES", names)
    c.add_parameter("SUBJECTS", "LABEL_PREFIXES", tuple(f"{n}:" for n in names))
    c.add_parameter("SUBJECTS", "USED", len(names))
    c.add_parameter("TRIAL", "ACTUAL_START_FIELD", (first + 1, 0))
    tmp = path.with_name(path.name + ".part.c3d")
    c.write(str(tmp))
    tmp.replace(path)
    return path
