"""Synchronised cameras: one video file or one image folder per camera, read frame by frame.

````DIR`` holds one entry per rig camera, matched by name (case, ``_``/``-`` and leading zeros
ignored: ``cam01.mp4`` ~ ``cam_1``; an image folder ``00_03/`` ~ camera ``00_03``), else, when
there are exactly as many entries as cameras, in sorted order. An entry is a video (any file
OpenCV reads: ``.mp4``, ``.avi``, ``.mov``, ``.mkv``, ...) or a folder of images whose names end
in their frame number (``00_03_00004500.jpg`` -> 4500).

Synchronisation: output frame ``k`` reads frame ``k + offset[v]`` of camera ``v``: a video's frame
index, or an image folder's ``k + offset[v]``-th image in frame-number order (image folders are
sequences like videos; the numbers in the names only order them). The frames run while every
camera has its frame (to the shortest camera). Videos must share one frame rate (a warning names
the odd ones out); image folders have none (give ``--fps``).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..core.cameras import CameraRig
from ..io.keypoints import frame_number

__all__ = ["VIDEO_SUFFIXES", "IMAGE_SUFFIXES", "CameraSource", "SyncedCameras", "open_cameras"]

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


def _norm(name: str) -> str:
    name = re.sub(r"[^a-z0-9]", "", name.lower())
    return re.sub(r"(?<=[a-z])0+(?=\d)", "", name)


@dataclass(frozen=True)
class CameraSource:
    """One camera's entry: ``path``, ``kind`` (``"video"`` or ``"images"``), ``count`` (frames),
    ``fps`` (videos; None for images), ``size`` ``(W, H)`` and ``files`` (an image folder's images
    in frame-number order)."""

    path: Path
    kind: str
    count: int
    fps: float | None
    size: tuple[int, int]
    files: tuple[Path, ...] = ()


def _probe(path: Path) -> CameraSource:
    import cv2

    if path.is_dir():
        files = {frame_number(p): p for p in sorted(path.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
        if not files:
            raise ValueError(f"--videos: {path} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        first = cv2.imread(str(files[min(files)]), cv2.IMREAD_COLOR)
        if first is None:
            raise ValueError(f"--videos: {files[min(files)]} is not a readable image")
        ordered = tuple(files[k] for k in sorted(files))
        return CameraSource(path, "images", len(files), None, (first.shape[1], first.shape[0]), ordered)
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise ValueError(f"--videos: OpenCV cannot open {path} as a video")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
        size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    finally:
        cap.release()
    return CameraSource(path, "video", count, fps, size)


def _entries(root: Path, names: Sequence[str]) -> list[Path]:
    if not root.is_dir():
        raise FileNotFoundError(f"--videos: {root} is not a folder")
    entries = sorted(p for p in root.iterdir() if p.is_dir() or p.suffix.lower() in VIDEO_SUFFIXES)
    if not entries:
        raise ValueError(f"--videos: {root} holds no videos ({', '.join(VIDEO_SUFFIXES)}) and no image folders")
    by_name = {_norm(p.stem if p.is_file() else p.name): p for p in entries}
    if all(n and _norm(n) in by_name for n in names):
        return [by_name[_norm(n)] for n in names]
    if len(entries) == len(names):
        log.info("--videos: %s do not match the camera names %s; using sorted order", [p.name for p in entries],
                 list(names))
        return entries
    raise ValueError(f"--videos: {root} has {len(entries)} videos/image folders {[p.name for p in entries]} for "
                     f"{len(names)} cameras {list(names)}: name them after the cameras or give one per camera")


class SyncedCameras:
    """The cameras of ``root`` in rig order (see the module docstring). Iterate for ``(frame,
    images)``: ``images`` one ``(H, W, 3)`` BGR uint8 array per camera (OpenCV's order)."""

    def __init__(self, sources: Sequence[CameraSource], offsets: Sequence[int]):
        if len(offsets) != len(sources):
            raise ValueError(f"--video-offsets: expected one per camera ({len(sources)}), got {len(offsets)}")
        kinds = {s.kind for s in sources}
        if len(kinds) != 1:
            raise ValueError(f"--videos: mix of videos and image folders {[s.path.name for s in sources]}; use one kind")
        self.sources = tuple(sources)
        self.offsets = tuple(int(o) for o in offsets)
        self.kind = kinds.pop()
        if any(o < 0 for o in self.offsets):
            raise ValueError(f"--video-offsets: expected frame indices >= 0, got {list(self.offsets)}")
        count = min(s.count - o for s, o in zip(self.sources, self.offsets))
        self.frames: list[int] = list(range(max(count, 0)))
        rates = [s.fps for s in self.sources if s.fps]
        self.fps: float | None = float(np.median(rates)) if rates else None
        odd = [s.path.name for s in self.sources if s.fps and self.fps and abs(s.fps - self.fps) > 0.01 * self.fps]
        if odd:
            log.warning("--videos: %s have another frame rate than %.3f fps; frames are matched by index", odd,
                        self.fps)

    @property
    def sizes(self) -> list[tuple[int, int]]:
        return [s.size for s in self.sources]

    def __len__(self) -> int:
        return len(self.frames)

    def read(self, frames: Sequence[int] | None = None) -> Iterator[tuple[int, list[np.ndarray]]]:
        """``(frame, images)`` for ``frames`` (default: all), in increasing order."""
        import cv2

        wanted = list(self.frames if frames is None else frames)
        if self.kind == "images":
            for f in wanted:
                images = []
                for s, o in zip(self.sources, self.offsets):
                    im = cv2.imread(str(s.files[f + o]), cv2.IMREAD_COLOR)
                    if im is None:
                        raise ValueError(f"--videos: {s.files[f + o]} is not a readable image")
                    images.append(im)
                yield f, images
            return
        caps = [cv2.VideoCapture(str(s.path)) for s in self.sources]
        try:
            position = [0] * len(caps)
            for f in wanted:
                images = []
                for v, (cap, o) in enumerate(zip(caps, self.offsets)):
                    target = f + o
                    if position[v] > target:  # backwards: seek
                        cap.set(cv2.CAP_PROP_POS_FRAMES, target)
                        position[v] = target
                    while position[v] < target:  # forwards: decode and drop (exact, unlike seeking)
                        if not cap.grab():
                            raise ValueError(f"--videos: {self.sources[v].path} ends before its frame {target}")
                        position[v] += 1
                    ok, im = cap.read()
                    if not ok:
                        raise ValueError(f"--videos: {self.sources[v].path} ends before its frame {target}")
                    position[v] = target + 1
                    images.append(im)
                yield f, images
        finally:
            for cap in caps:
                cap.release()

    def __iter__(self) -> Iterator[tuple[int, list[np.ndarray]]]:
        return self.read()


def open_cameras(root: str | Path, rig: CameraRig, offsets: Sequence[int] | None = None) -> SyncedCameras:
    """The synchronised cameras of ``root`` for ``rig`` (see the module docstring).

    Raises:
        ValueError: entries that do not match the cameras, unreadable files, or images whose
            size differs from the rig's.
    """
    sources = [_probe(p) for p in _entries(Path(root), rig.names)]
    for cam, s in zip(rig, sources):
        if cam.image_size is not None and tuple(cam.image_size) != s.size:
            raise ValueError(f"--videos: {s.path.name} is {s.size[0]}x{s.size[1]}, camera {cam.name} of the rig "
                             f"{cam.image_size[0]}x{cam.image_size[1]}")
    return SyncedCameras(sources, offsets if offsets is not None else [0] * len(sources))
