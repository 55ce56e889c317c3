"""The 3D skeletons reprojected over each camera's video, coloured by track id.

:class:`OverlayWriter` writes one ``<camera>.mp4`` per camera (OpenCV, ``mp4v``) as the frames
come out of inference: the image, each person's limbs through the camera's full projection
(distortion included) in the colour of its track id (:func:`track_colour`; tentative people
without an id in grey) with the id beside the head, and the frame number in a corner.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.cameras import CameraRig
from ..core.skeletons import get_skeleton

__all__ = ["OverlayWriter", "track_colour"]

#: Tableau-10, RGB.
_PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
            (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))
_GREY = (160, 160, 160)


def track_colour(track_id: int | None) -> tuple[int, int, int]:
    """The RGB colour of a track id (the same in the overlay and the Rerun recording)."""
    if track_id is None:
        return _GREY
    return _PALETTE[int(track_id) % len(_PALETTE)]


class OverlayWriter:
    """One mp4 per camera of ``rig`` in ``folder`` at ``fps``; use as a context manager.

    Args:
        folder: created when missing; ``<camera name>.mp4`` each.
        rig: the cameras (names, projection, image sizes).
        fps: the videos' frame rate.
        skeleton: the model skeleton of the people drawn (limbs).
        scale: draw on images resized by this factor (0.5: half width and height).
    """

    def __init__(self, folder: str | Path, rig: CameraRig, fps: float, skeleton: str, scale: float = 1.0):
        if not fps > 0:
            raise ValueError(f"--overlay: the frame rate must be > 0, got {fps}")
        if not 0 < scale <= 1:
            raise ValueError(f"--overlay-scale: expected in (0, 1], got {scale}")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.rig = rig
        self.fps = float(fps)
        self.scale = float(scale)
        self.limbs = get_skeleton(skeleton).limbs
        self.paths = [self.folder / f"{cam.name}.mp4" for cam in rig]
        self._writers: list[Any] = []

    def add(self, frame: int, images: Sequence[np.ndarray], people: Sequence[Any]) -> None:
        """Draws one frame: ``images`` RGB per camera, ``people`` with ``id`` and ``joints`` (world mm)."""
        import cv2

        if len(images) != len(self.rig):
            raise ValueError(f"--overlay: expected {len(self.rig)} images, got {len(images)}")
        for v, (cam, image) in enumerate(zip(self.rig, images)):
            canvas = cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2BGR)
            if self.scale != 1.0:
                canvas = cv2.resize(canvas, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_AREA)
            if len(self._writers) <= v:
                h, w = canvas.shape[:2]
                writer = cv2.VideoWriter(str(self.paths[v]), cv2.VideoWriter.fourcc(*"mp4v"), self.fps, (w, h))
                if not writer.isOpened():
                    raise ValueError(f"--overlay: OpenCV cannot write {self.paths[v]} (mp4v)")
                self._writers.append(writer)
            thickness = max(2, int(round(4 * self.scale)))
            for person in people:
                joints = np.asarray(person.joints, dtype=np.float64)
                finite = np.all(np.isfinite(joints), axis=1)
                uv, ok = np.full((len(joints), 2), np.nan), np.zeros(len(joints), dtype=bool)
                if finite.any():
                    uv[finite], ok[finite] = cam.project(joints[finite])
                uv = uv * self.scale
                r, g, b = track_colour(person.id)
                for s, e in self.limbs:
                    if ok[s] and ok[e]:
                        cv2.line(canvas, (int(uv[s, 0]), int(uv[s, 1])), (int(uv[e, 0]), int(uv[e, 1])), (b, g, r),
                                 thickness, cv2.LINE_AA)
                if person.id is not None and ok.any():
                    top = uv[ok][np.argmin(uv[ok][:, 1])]
                    cv2.putText(canvas, str(person.id), (int(top[0]), int(top[1]) - 10), cv2.FONT_HERSHEY_SIMPLEX,
                                1.5 * self.scale + 0.3, (b, g, r), thickness, cv2.LINE_AA)
            cv2.putText(canvas, f"{frame}", (10, canvas.shape[0] - 12), cv2.FONT_HERSHEY_SIMPLEX,
                        1.2 * self.scale + 0.3, (255, 255, 255), max(1, thickness // 2), cv2.LINE_AA)
            self._writers[v].write(canvas)

    def close(self) -> list[Path]:
        """Finishes the files; returns the paths written."""
        for writer in self._writers:
            writer.release()
        written = self.paths[:len(self._writers)]
        self._writers = []
        return written

    def __enter__(self) -> "OverlayWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
