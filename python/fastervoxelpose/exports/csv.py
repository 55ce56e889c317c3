"""CSV (spreadsheets, pandas, anipose / FreeMoCap style): all tracks in one file.

One row per frame and track: ``frame,time,track``, then ``<Marker>_x,<Marker>_y,<Marker>_z,
<Marker>_confidence`` per marker (:mod:`.markers` names), in the rig's world axes (z up) and
millimetres; ``time`` = frame / fps in seconds. A missing joint has empty coordinates and
confidence 0. Rows are sorted by frame, then track.
"""

from __future__ import annotations

import csv as _csv
from pathlib import Path
from typing import Sequence

import numpy as np

from ..tracking.trajectories import Trajectory
from .markers import marker_set

__all__ = ["write_csv", "csv_columns"]


def csv_columns(names: Sequence[str]) -> list[str]:
    """The header of a CSV export with markers ``names``."""
    return ["frame", "time", "track"] + [f"{n}_{c}" for n in names for c in ("x", "y", "z", "confidence")]


def write_csv(path: str | Path, trajectories: Sequence[Trajectory], fps: float) -> Path:
    """Writes ``trajectories`` to one CSV file (temporary name, then renamed). Returns the path.

    Raises:
        ValueError: no trajectories, ``fps`` not positive, or tracks with different markers.
    """
    if not trajectories:
        raise ValueError("trajectories: nothing to write (no tracked person)")
    if not fps > 0:
        raise ValueError(f"fps: expected > 0, got {fps}")
    path = Path(path)
    sets = [marker_set(t) for t in trajectories]
    names = sets[0].names
    if any(s.names != names for s in sets):
        raise ValueError("trajectories: the tracks have different marker sets; one CSV needs one")
    rows = []
    for t, m in zip(trajectories, sets):
        for k, frame in enumerate(t.frames):
            values: list[str] = [str(int(frame)), f"{frame / fps:.6f}", str(t.id)]
            for j in range(len(names)):
                p = m.positions[k, j]
                ok = bool(np.all(np.isfinite(p)))
                values += [f"{v:.2f}" if ok else "" for v in p] + [f"{m.confidence[k, j] if ok else 0.0:.4f}"]
            rows.append((int(frame), t.id, values))
    rows.sort(key=lambda r: (r[0], r[1]))
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", newline="") as f:
        writer = _csv.writer(f)
        writer.writerow(csv_columns(names))
        writer.writerows(r[2] for r in rows)
    tmp.replace(path)
    return path
