"""Inference results as files: one :class:`Person` per detected person, written one frame per
JSON line by :class:`JsonlWriter` and read back by :func:`read_jsonl`, and :class:`PoseArrays`
(the same frames as arrays).

A line, in world millimetres (``id``: the track id, ``null`` while a track is tentative)::

    {"frame": 300, "people": [{"id": 0, "score": 0.93, "skeleton": "coco17", "joints": [[x, y, z], ...]}]}
"""

from __future__ import annotations

import io
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Person", "FrameResult", "JsonlWriter", "read_jsonl", "PoseArrays"]

log = logging.getLogger(__name__)


@dataclass
class Person:
    id: int | None
    score: float
    skeleton: str
    joints: np.ndarray  # (J, 3) world mm
    #: (J, 2) per joint the views it was re-triangulated from (0: the network's joint) and the RMS
    #: reprojection error over them in pixels (NaN for 0 views); None without refinement
    confidence: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"id": self.id, "score": round(float(self.score), 4), "skeleton": self.skeleton,
                               "joints": [[round(float(v), 1) for v in j] for j in self.joints]}
        if self.confidence is not None:
            doc["confidence"] = [[int(n), round(float(r), 2) if np.isfinite(r) else None] for n, r in self.confidence]
        return doc


class JsonlWriter:
    """Writes one JSON object per line, unbuffered, each line in one ``write`` call, so a reader
    sees whole lines. A write that fails part-way (disk full, file size limit) cuts the file back
    to its last whole line before the error propagates. A process killed (SIGKILL) inside a write
    of more than a page may leave a torn last line: :func:`read_jsonl` drops it. Use as a context
    manager."""

    def __init__(self, path: str | Path, fsync: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: io.FileIO | None = open(self.path, "wb", buffering=0)
        self._size = 0  # bytes of whole lines written
        self._fsync = fsync

    def write(self, doc: dict[str, Any]) -> None:
        if self._file is None:
            raise ValueError(f"{self.path}: writer is closed")
        line = memoryview((json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8"))
        try:
            while line:
                line = line[self._file.write(line) or 0:]
            if self._fsync:
                os.fsync(self._file.fileno())
        except BaseException:  # OSError (disk full), or Ctrl-C between two partial writes
            try:  # cut back to the last whole line; a device (/dev/full) cannot be truncated
                os.ftruncate(self._file.fileno(), self._size)
                self._file.seek(self._size)
            except OSError:
                pass
            raise  # the write's own error (ENOSPC, EFBIG), never the truncate's
        self._size = self._file.tell()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> "JsonlWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The frames of a poses JSONL file (one dict per line). A last line without its newline that
    is not valid JSON is the torn tail of a writer killed mid-line (the kernel may stop a write at
    a page boundary on SIGKILL): it is dropped with a warning."""
    out = []
    text = Path(path).read_text()
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        try:
            json.loads(lines[-1])
        except json.JSONDecodeError:
            log.warning("%s: dropping the unterminated last line (%d bytes), torn by a crash", path, len(lines[-1]))
            lines.pop()
    for i, line in enumerate(lines):
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}: line {i + 1} is not valid JSON ({exc})") from exc
    return out


@dataclass
class PoseArrays:
    """Collects results for the optional ``.npz``: poses ``(F, K, J, 3)`` (NaN padding), scores,
    ids (-1 padding), frame numbers and the per-joint confidence of the refinement,
    ``confidence_views`` ``(F, K, J)`` (0: the network's joint) and ``confidence_residual_px``
    (NaN where not re-triangulated)."""

    frames: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    scores: list[np.ndarray] = field(default_factory=list)
    ids: list[np.ndarray] = field(default_factory=list)
    confidence: list[np.ndarray] = field(default_factory=list)

    def add(self, result: FrameResult) -> None:
        self.frames.append(result.frame)
        self.poses.append(np.stack([p.joints for p in result.people]) if result.people else np.zeros((0, 0, 3)))
        self.scores.append(np.array([p.score for p in result.people]))
        self.ids.append(np.array([-1 if p.id is None else p.id for p in result.people]))
        J = len(result.people[0].joints) if result.people else 0
        self.confidence.append(np.stack([p.confidence if p.confidence is not None else np.full((J, 2), np.nan)
                                         for p in result.people]) if result.people else np.zeros((0, 0, 2)))

    def add_json(self, doc: dict[str, Any]) -> None:
        """Adds a frame read back from a poses JSONL line (``--resume``)."""
        people = doc["people"]
        self.frames.append(int(doc["frame"]))
        self.poses.append(np.array([p["joints"] for p in people], dtype=np.float64) if people
                          else np.zeros((0, 0, 3)))
        self.scores.append(np.array([p["score"] for p in people], dtype=np.float64))
        self.ids.append(np.array([-1 if p["id"] is None else p["id"] for p in people], dtype=np.int64))
        J = len(people[0]["joints"]) if people else 0
        self.confidence.append(np.array([p["confidence"] if p.get("confidence") is not None else np.full((J, 2), np.nan)
                                         for p in people], dtype=np.float64) if people else np.zeros((0, 0, 2)))

    def keep(self, count: int) -> None:
        """Keeps the first ``count`` frames (those a file written alongside holds)."""
        for name in ("frames", "poses", "scores", "ids", "confidence"):
            del getattr(self, name)[count:]

    def save(self, path: str | Path, num_joints: int) -> None:
        """Writes the ``.npz`` to exactly ``path`` (no ``.npz`` suffix added)."""
        K = max([len(s) for s in self.scores] + [1])
        F = len(self.frames)
        poses = np.full((F, K, num_joints, 3), np.nan, dtype=np.float32)
        scores = np.full((F, K), np.nan, dtype=np.float32)
        ids = np.full((F, K), -1, dtype=np.int64)
        views = np.zeros((F, K, num_joints), dtype=np.int64)
        residual = np.full((F, K, num_joints), np.nan, dtype=np.float32)
        for i, (p, s, d, c) in enumerate(zip(self.poses, self.scores, self.ids, self.confidence)):
            if not len(s):
                continue
            poses[i, :len(s)] = p
            scores[i, :len(s)] = s
            ids[i, :len(s)] = d
            views[i, :len(s)] = np.nan_to_num(c[..., 0]).astype(np.int64)
            residual[i, :len(s)] = c[..., 1]
        with open(path, "wb") as f:  # a file object: numpy adds no ".npz" to the name
            np.savez_compressed(f, frames=np.array(self.frames, dtype=np.int64), poses=poses, scores=scores, ids=ids,
                                confidence_views=views, confidence_residual_px=residual)


@dataclass
class FrameResult:
    """One frame's result, the one result type of inference (``run_inference`` and
    :class:`~fastervoxelpose.runtime.pipeline.Pipeline`, where it is also named ``PipelineResult``).

    ``frame`` is the frame number (the :class:`~fastervoxelpose.io.sources.FrameInput`'s, else the
    index); ``people`` the valid detections, best first, with track ids (``None`` while tentative
    or without tracking); ``output`` the model's :class:`~fastervoxelpose.models.PoseOutput` or
    :class:`~fastervoxelpose.runtime.onnx.OnnxOutput` (a batch of one; a consumer may set it to
    ``None`` once used); ``index`` counts the frames of the run from 0. Times in seconds:
    ``arrival_s`` (``time.perf_counter``) when the source handed the frame over, ``latency_s``
    from then to this result, ``prepare_s`` the first geometry stage, ``network_s`` the rest of
    the model, ``refine_s`` the refinement, the tracker and the smoother."""

    frame: int
    people: list[Person]
    output: Any = None
    index: int = 0
    arrival_s: float = 0.0
    latency_s: float = 0.0
    prepare_s: float = 0.0
    network_s: float = 0.0
    refine_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """The inference JSONL line of this frame (as ``fastervoxelpose infer`` writes it)."""
        return {"frame": int(self.frame), "people": [p.to_json() for p in self.people]}
