"""A Rerun recording of a run: the cameras, their images and the 3D skeletons by track id.

:class:`RerunRecording` logs to an ``.rrd`` file (``path``), to a spawned viewer (``spawn``), or
both. The world is z up in millimetres (the rig's). Entities:

* ``world/cameras/<name>``: the camera's pose (``Transform3D``, camera -> world) and its pinhole
  (``Pinhole``: the intrinsics at the logged image size, RDF axes; lens distortion is not drawn);
  ``world/cameras/<name>/image`` its JPEG-compressed image per frame, when images are given;
* ``world/people/<track id>``: per frame the person's joints (``Points3D``) and limbs
  (``LineStrips3D``) in the track's colour (:func:`fastervoxelpose.video.overlay.track_colour`),
  labelled with the id; a track missing from a frame is cleared there. People without an id
  (tentative tracks) go to ``world/people/tentative``, grey.

Timeline ``frame``: the frame number. Needs ``rerun-sdk`` (``pip install 'fastervoxelpose[viz]'``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.cameras import CameraRig
from ..core.skeletons import get_skeleton

__all__ = ["RerunRecording", "rerun_module"]


def rerun_module(option: str = "--rrd") -> Any:
    """``rerun``, or a ValueError naming ``option`` when rerun-sdk is not installed."""
    try:
        import rerun as rr  # type: ignore[import-not-found]
    except ImportError:
        raise ValueError(f"{option}: needs rerun-sdk, which is not installed (pip install rerun-sdk, or pip install "
                         "'fastervoxelpose[viz]')") from None
    return rr


class RerunRecording:
    """Logs frames to Rerun (see the module docstring); use as a context manager.

    Args:
        rig: the cameras.
        skeleton: the model skeleton of the people (limbs).
        path: the ``.rrd`` file to write (None: none).
        spawn: also stream to a Rerun viewer started for it.
        image_scale: images are logged resized by this factor (smaller files).
        jpeg_quality: of the logged images.
    """

    def __init__(self, rig: CameraRig, skeleton: str, path: str | Path | None = None, spawn: bool = False,
                 image_scale: float = 0.5, jpeg_quality: int = 75):
        if path is None and not spawn:
            raise ValueError("RerunRecording: give a path, spawn=True, or both")
        if not 0 < image_scale <= 1:
            raise ValueError(f"image_scale: expected in (0, 1], got {image_scale}")
        rr = rerun_module("--rrd" if path is not None else "--rerun")
        self._rr = rr
        self.rig = rig
        self.limbs = get_skeleton(skeleton).limbs
        self.image_scale = float(image_scale)
        self.jpeg_quality = int(jpeg_quality)
        self.path = Path(path) if path is not None else None
        self._rec = rr.RecordingStream("fastervoxelpose")
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._rec.save(str(self.path))
        if spawn:
            self._rec.spawn()
        self._shown: set[str] = set()
        self._log_cameras()

    def _log_cameras(self) -> None:
        rr, rec = self._rr, self._rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for cam in self.rig:
            path = f"world/cameras/{cam.name}"
            rec.log(path, rr.Transform3D(translation=cam.centre, mat3x3=cam.R.T), static=True)
            if cam.image_size is not None:
                s = self.image_scale
                K = cam.K.copy()
                K[:2] *= s
                w, h = cam.image_size
                rec.log(path, rr.Pinhole(image_from_camera=K, resolution=[round(w * s), round(h * s)],
                                         camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=500.0), static=True)

    def log(self, frame: int, people: Sequence[Any], images: Sequence[np.ndarray] | None = None) -> None:
        """Logs one frame: ``people`` with ``id`` and ``joints`` (world mm); ``images`` RGB per
        camera (optional)."""
        import cv2

        from .overlay import track_colour

        rr, rec = self._rr, self._rec
        rec.set_time("frame", sequence=int(frame))
        if images is not None:
            for cam, image in zip(self.rig, images):
                im = np.asarray(image)
                if self.image_scale != 1.0:
                    im = cv2.resize(im, None, fx=self.image_scale, fy=self.image_scale, interpolation=cv2.INTER_AREA)
                rec.log(f"world/cameras/{cam.name}/image", rr.Image(im).compress(jpeg_quality=self.jpeg_quality))
        groups: dict[str, list[Any]] = {}
        for person in people:
            groups.setdefault("tentative" if person.id is None else str(person.id), []).append(person)
        for name, members in groups.items():
            colour = track_colour(None if name == "tentative" else int(name))
            strips, points = [], []
            for person in members:
                joints = np.asarray(person.joints, dtype=np.float64)
                ok = np.all(np.isfinite(joints), axis=1)
                strips += [[joints[s], joints[e]] for s, e in self.limbs if ok[s] and ok[e]]
                points.append(joints[ok])
            label = "tentative" if name == "tentative" else f"id {name}"
            rec.log(f"world/people/{name}", rr.Points3D(np.concatenate(points), colors=colour, radii=15.0),
                    rr.LineStrips3D(strips, colors=colour, radii=8.0, labels=[label] * len(strips)))
        for gone in self._shown - set(groups):
            rec.log(f"world/people/{gone}", rr.Clear(recursive=False))
        self._shown = set(groups)

    def close(self) -> None:
        """Flushes and closes the recording (the ``.rrd`` is complete after this)."""
        if self._rec is not None:
            self._rec.flush()
            self._rec.disconnect()
            self._rec = None

    def __enter__(self) -> "RerunRecording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
