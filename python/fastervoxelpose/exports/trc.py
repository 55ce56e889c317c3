"""TRC (OpenSim / Pose2Sim marker trajectories): one file per track.

The layout is Pose2Sim's (``PathFileType 4``, tab separated, one ``X/Y/Z`` triple per marker, its
marker names: :mod:`.markers`), in metres with y up (``(X, Y, Z) = (y, z, x)`` of the z-up world,
Pose2Sim's convention). ``Frame#`` counts from 1; ``Time`` is the source frame number / fps, and
``OrigDataStartFrame`` the first source frame. A missing marker is an empty field (OpenSim and
pandas read it as NaN). TRC has no confidence column.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..tracking.trajectories import Trajectory
from .markers import marker_set, world_to_y_up

__all__ = ["write_trc", "read_trc", "TrcData"]


def _number(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.6f}"


def write_trc(path: str | Path, trajectory: Trajectory, fps: float) -> Path:
    """Writes one track to ``path`` (written to a temporary name, then renamed: a failure leaves
    no half file). Returns the path.

    Raises:
        ValueError: ``fps`` not positive.
    """
    if not fps > 0:
        raise ValueError(f"fps: expected > 0, got {fps}")
    path = Path(path)
    markers = marker_set(trajectory)
    xyz = world_to_y_up(markers.positions) / 1000.0  # (T, M, 3) m
    T, M = xyz.shape[:2]
    rate = f"{fps:g}"
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate}\t{rate}\t{T}\t{M}\tm\t{rate}\t{int(trajectory.frames[0]) if T else 0}\t{T}",
             "\t".join(["Frame#", "Time"] + [f"{n}\t\t" for n in markers.names]).rstrip("\t"),
             "\t".join(["", ""] + [f"X{i}\tY{i}\tZ{i}" for i in range(1, M + 1)])]
    for t in range(T):
        values = "\t".join(_number(v) for v in xyz[t].ravel())
        lines.append(f"{t + 1}\t{trajectory.frames[t] / fps:.6f}\t{values}")
    tmp = path.with_name(path.name + ".part")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


@dataclass(frozen=True)
class TrcData:
    """A TRC file read back: ``rate`` (Hz), ``units``, marker ``names``, ``frame`` ``(T,)`` (the
    ``Frame#`` column), ``time`` ``(T,)`` and ``positions`` ``(T, M, 3)`` in the file's axes and
    units (NaN where empty)."""

    rate: float
    units: str
    names: tuple[str, ...]
    frame: np.ndarray
    time: np.ndarray
    positions: np.ndarray


def read_trc(path: str | Path) -> TrcData:
    """Reads a TRC file (ours or Pose2Sim's; tab separated, ``PathFileType 4``).

    Raises:
        ValueError: a file that is not a TRC marker file.
    """
    lines = Path(path).read_text().splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise ValueError(f"{path}: not a TRC file (expected a 'PathFileType' header)")
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    header = dict(zip(keys, values))
    names = tuple(n for n in lines[3].split("\t")[2:] if n.strip())
    M = int(header["NumMarkers"])
    if len(names) != M:
        raise ValueError(f"{path}: NumMarkers {M} but {len(names)} marker names")
    rows = [line.split("\t") for line in lines[5:] if line.strip()]
    frame = np.array([int(float(r[0])) for r in rows])
    time = np.array([float(r[1]) for r in rows])
    positions = np.full((len(rows), M * 3), np.nan)
    for i, r in enumerate(rows):
        for k, v in enumerate(r[2:2 + 3 * M]):
            if v.strip():
                positions[i, k] = float(v)
    return TrcData(float(header["DataRate"]), header["Units"], names, frame, time, positions.reshape(-1, M, 3))
