"""Exports of tracked 3D poses: TRC, C3D, BVH and CSV (docs/EXPORTS.md).

:func:`export` writes one format from per-track :class:`~fastervoxelpose.tracking.trajectories.Trajectory`
objects (:func:`~fastervoxelpose.tracking.trajectories.collect_trajectories` makes them from inference
results or a poses JSONL), Butterworth-smoothed by default
(:func:`~fastervoxelpose.tracking.smoothing.butterworth`). TRC and BVH hold one subject per file
(``<stem>_P<id>.trc``); C3D and CSV hold every track in one file, one subject per track.

>>> from fastervoxelpose.tracking.trajectories import load_trajectories
>>> from fastervoxelpose.exports import export
>>> export("trc", load_trajectories("poses.jsonl"), "out/poses", fps=60)  # doctest: +SKIP
[PosixPath('out/poses_P0.trc'), PosixPath('out/poses_P1.trc')]
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

from ..tracking.smoothing import ButterworthConfig, smooth_trajectories
from ..tracking.trajectories import Trajectory
from .bvh import write_bvh
from .c3d import subject_name, write_c3d
from .csv import write_csv
from .markers import MARKER_NAMES, marker_set
from .trc import read_trc, write_trc

__all__ = ["FORMATS", "export", "write_trc", "read_trc", "write_c3d", "write_bvh", "write_csv", "MARKER_NAMES",
           "marker_set"]

log = logging.getLogger(__name__)

#: Export formats and their file suffixes.
FORMATS = {"trc": ".trc", "c3d": ".c3d", "bvh": ".bvh", "csv": ".csv"}


def export(fmt: str, trajectories: Sequence[Trajectory], stem: str | Path, fps: float,
           smooth: ButterworthConfig | None = ButterworthConfig()) -> list[Path]:
    """Writes ``trajectories`` in ``fmt`` next to ``stem`` (a path without suffix).

    Args:
        fmt: ``"trc"``, ``"c3d"``, ``"bvh"`` or ``"csv"``.
        trajectories: the tracks (each one subject).
        stem: ``out/poses`` -> ``out/poses.c3d``, ``out/poses_P0.trc``, ...
        fps: the frame rate.
        smooth: the zero-phase Butterworth filter applied first (default Pose2Sim's 4th order,
            6 Hz); None exports the joints as they are.

    Returns:
        The files written.

    Raises:
        ValueError: an unknown format, no trajectories, or what the writer refuses.
    """
    if fmt not in FORMATS:
        raise ValueError(f"--export: expected one of {sorted(FORMATS)}, got {fmt!r}")
    if not trajectories:
        raise ValueError(f"--export {fmt}: no tracked person to export (people get ids from their "
                         "--track-min-hits-th frame; --no-track gives none)")
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    tracks = smooth_trajectories(trajectories, fps, smooth) if smooth is not None else list(trajectories)
    suffix = FORMATS[fmt]
    if fmt == "c3d":
        return [write_c3d(stem.with_name(stem.name + suffix), tracks, fps)]
    if fmt == "csv":
        return [write_csv(stem.with_name(stem.name + suffix), tracks, fps)]
    if fmt == "trc":
        return [write_trc(stem.with_name(f"{stem.name}_{subject_name(t)}{suffix}"), t, fps) for t in tracks]
    written = []
    for t in tracks:
        try:
            written.append(write_bvh(stem.with_name(f"{stem.name}_{subject_name(t)}{suffix}"), t, fps))
        except ValueError as exc:  # a short track that never has every joint: no rest pose
            log.warning("--export bvh: track %d skipped: %s", t.id, exc)
    return written
