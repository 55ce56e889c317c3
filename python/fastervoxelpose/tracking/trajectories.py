"""Per-track 3D trajectories: the frames of inference regrouped by track id.

Inference gives one list of people per frame (:class:`~fastervoxelpose.runtime.inference.FrameResult`, a
:class:`~fastervoxelpose.runtime.pipeline.PipelineResult` or a line of the poses JSONL). Smoothing and the
exports work per subject, so :func:`collect_trajectories` regroups the people by their track id
into :class:`Trajectory` objects: one row per frame from the track's first to its last frame, NaN
where the track was not seen. People without an id (tentative tracks, ``--no-track``) belong to no
subject and are left out.

Per-joint confidence, in [0, 1]: the person's detection ``"score"`` times the 2D support of the
joint where the refinement wrote its ``"confidence"`` (``[views, rms_px]`` per joint,
:mod:`fastervoxelpose.refine`): 1 for a joint re-triangulated from 3 or more views, 2/3 from 2
views, 1/3 where fewer than two views agreed and the network's joint was kept (on synthetic scenes
two-view joints are about 2-4x as far off as joints of 3-5 views, docs/MODEL_ZOO.md). A plain
``(J,)`` confidence is taken as it is; without one, the score for every joint.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["Trajectory", "collect_trajectories", "load_trajectories"]


@dataclass(frozen=True)
class Trajectory:
    """One subject over time.

    Attributes:
        id: the track id.
        skeleton: the joint set's name (:mod:`fastervoxelpose.core.skeletons`).
        frames: ``(T,)`` consecutive frame numbers, first to last frame of the track.
        joints: ``(T, J, 3)`` world millimetres (z up); NaN where the joint or the frame is missing.
        confidence: ``(T, J)`` in [0, 1]; 0 where missing.
    """

    id: int
    skeleton: str
    frames: np.ndarray
    joints: np.ndarray
    confidence: np.ndarray

    def __post_init__(self) -> None:
        T = len(self.frames)
        if self.joints.ndim != 3 or self.joints.shape[0] != T or self.joints.shape[2] != 3:
            raise ValueError(f"joints: expected ({T}, J, 3), got {self.joints.shape}")
        if self.confidence.shape != self.joints.shape[:2]:
            raise ValueError(f"confidence: expected {self.joints.shape[:2]}, got {self.confidence.shape}")
        if T > 1 and np.any(np.diff(self.frames) != 1):
            raise ValueError("frames: expected consecutive frame numbers")

    @property
    def num_joints(self) -> int:
        return int(self.joints.shape[1])

    @property
    def present(self) -> np.ndarray:
        """``(T, J)`` bool: the joint has a position."""
        return np.all(np.isfinite(self.joints), axis=-1)

    def with_joints(self, joints: np.ndarray, confidence: np.ndarray | None = None) -> "Trajectory":
        """A copy with other positions (and confidence)."""
        return replace(self, joints=joints, confidence=self.confidence if confidence is None else confidence)


def _person_fields(person: Any) -> tuple[int | None, str, np.ndarray, float, Any]:
    if isinstance(person, dict):
        return (person.get("id"), str(person["skeleton"]), np.asarray(person["joints"], dtype=np.float64),
                float(person.get("score", 1.0)), person.get("confidence"))
    return (person.id, str(person.skeleton), np.asarray(person.joints, dtype=np.float64), float(person.score),
            getattr(person, "confidence", None))


def joint_confidence(score: float, confidence: Any, joints: int) -> np.ndarray:
    """``(J,)`` per-joint confidence in [0, 1] from a person's score and its ``"confidence"``
    (``None``, ``(J,)``, or the refinement's ``(J, 2)`` ``[views, rms_px]``; module docstring)."""
    if confidence is None:
        return np.full(joints, score)
    conf = np.asarray(confidence, dtype=np.float64)
    if conf.ndim == 2 and conf.shape[1] == 2:
        views = np.nan_to_num(conf[:, 0])
        return score * np.clip(views, 1, 3) / 3
    return conf


def collect_trajectories(frames: Iterable[Any]) -> list[Trajectory]:
    """Regroups per-frame results by track id.

    Args:
        frames: per-frame results in increasing frame order: JSONL dicts (``{"frame", "people"}``),
            :class:`~fastervoxelpose.runtime.inference.FrameResult` or
            :class:`~fastervoxelpose.runtime.pipeline.PipelineResult`.

    Returns:
        One :class:`Trajectory` per track id, sorted by id.

    Raises:
        ValueError: frames out of order, a track seen twice in one frame, or a track whose
            skeleton or joint count changes.
    """
    rows: dict[int, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
    skeletons: dict[int, str] = {}
    last = None
    for item in frames:
        frame = int(item["frame"] if isinstance(item, dict) else item.frame)
        people = item["people"] if isinstance(item, dict) else item.people
        if last is not None and frame <= last:
            raise ValueError(f"frames: expected increasing frame numbers, got {frame} after {last}")
        last = frame
        for person in people:
            pid, skeleton, joints, score, confidence = _person_fields(person)
            if pid is None:
                continue
            pid = int(pid)
            conf = joint_confidence(score, confidence, len(joints))
            if joints.ndim != 2 or joints.shape[1] != 3 or conf.shape != (len(joints),):
                raise ValueError(f"frame {frame}, track {pid}: expected joints (J, 3) and confidence (J,), got "
                                 f"{joints.shape} and {conf.shape}")
            if skeletons.setdefault(pid, skeleton) != skeleton:
                raise ValueError(f"track {pid}: skeleton changes from {skeletons[pid]!r} to {skeleton!r}")
            track = rows.setdefault(pid, {})
            if frame in track:
                raise ValueError(f"frame {frame}: track {pid} appears twice")
            if track and len(next(iter(track.values()))[0]) != len(joints):
                raise ValueError(f"track {pid}: joint count changes at frame {frame}")
            track[frame] = (joints, conf)
    out = []
    for pid in sorted(rows):
        track = rows[pid]
        first, end = min(track), max(track) + 1
        J = len(next(iter(track.values()))[0])
        joints = np.full((end - first, J, 3), np.nan)
        conf = np.zeros((end - first, J))
        for f, (j, c) in track.items():
            joints[f - first] = j
            conf[f - first] = c
        ok = np.all(np.isfinite(joints), axis=-1)
        conf = np.where(ok, np.clip(conf, 0.0, 1.0), 0.0)
        out.append(Trajectory(pid, skeletons[pid], np.arange(first, end), joints, conf))
    return out


def load_trajectories(path: str | Path) -> list[Trajectory]:
    """The trajectories of a poses JSONL file written by ``fastervoxelpose infer``."""
    from ..io.results import read_jsonl

    return collect_trajectories(read_jsonl(path))
