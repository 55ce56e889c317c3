"""Cameras and camera rigs, in one explicit convention.

World coordinates are millimetres, z up. A camera is

* ``R``: rotation world -> camera (a proper rotation, det +1),
* ``centre``: the camera centre in world millimetres,
* ``fx, fy, cx, cy``: pinhole intrinsics in pixels,
* ``dist``: OpenCV distortion ``(k1, k2, p1, p2, k3)``,
* ``image_size``: ``(width, height)`` in pixels, when known.

A world point ``X`` maps to camera coordinates ``x_cam = R (X - centre)`` (OpenCV's ``R X + t``
with ``t = -R centre``), then to pixels through the OpenCV distortion model. Points behind the
camera are invalid, never mirrored. Build cameras with the constructor that says what you have:
:meth:`Camera.from_opencv` (``R`` or ``rvec``, and ``tvec``) or :meth:`Camera.from_rotation_centre`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import cv2
import numpy as np

from . import kernels
from .validation import as_float_array


@dataclass(frozen=True)
class Camera:
    """A calibrated camera; see the module docstring for the convention."""

    R: np.ndarray
    centre: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    image_size: tuple[int, int] | None = None
    name: str = ""

    def __post_init__(self) -> None:
        R = as_float_array(self.R, "R", (3, 3))
        centre = as_float_array(self.centre, "centre", (3,))
        dist = as_float_array(self.dist, "dist", (5,))
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
            raise ValueError(
                f"R: expected a rotation world->camera (R R^T = I, det R = +1), got det R = {np.linalg.det(R):.4f}"
                f" and |R R^T - I| = {np.abs(R @ R.T - np.eye(3)).max():.2e}"
            )
        for key in ("fx", "fy", "cx", "cy"):
            try:
                value = float(getattr(self, key))
            except (TypeError, ValueError):
                raise ValueError(f"{key}: expected a number, got {getattr(self, key)!r}") from None
            if not np.isfinite(value) or (key in ("fx", "fy") and value <= 0):
                raise ValueError(f"{key}: expected a finite{' positive' if key in ('fx', 'fy') else ''} value, got {value}")
            object.__setattr__(self, key, value)
        if self.image_size is not None:
            try:
                size = tuple(int(s) for s in self.image_size)
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"image_size: expected (width, height) > 0, got {self.image_size!r}") from None
            if len(size) != 2 or min(size) <= 0:
                raise ValueError(f"image_size: expected (width, height) > 0, got {self.image_size}")
            object.__setattr__(self, "image_size", size)
        for key, value in (("R", R), ("centre", centre), ("dist", dist)):
            value.setflags(write=False)
            object.__setattr__(self, key, value)

    # --- constructors -------------------------------------------------------------------------
    @classmethod
    def from_opencv(
        cls,
        K: np.ndarray,
        dist: Sequence[float] | None = None,
        *,
        R: np.ndarray | None = None,
        rvec: np.ndarray | None = None,
        tvec: np.ndarray,
        image_size: tuple[int, int] | None = None,
        name: str = "",
    ) -> "Camera":
        """From OpenCV extrinsics ``x_cam = R X + tvec`` (give ``R`` or Rodrigues ``rvec``; ``tvec``
        in world units, mm), intrinsic matrix ``K`` and OpenCV ``dist`` (4, 5 or more values;
        only k1 k2 p1 p2 k3 are used, more non-zero values are rejected)."""
        if (R is None) == (rvec is None):
            raise ValueError("R, rvec: expected exactly one of R (3x3) or rvec (3,), got "
                             f"{'both' if R is not None else 'neither'}")
        if R is None:
            R = cv2.Rodrigues(as_float_array(rvec, "rvec", (3,)).reshape(3, 1))[0]
        R = as_float_array(R, "R", (3, 3))
        t = as_float_array(np.asarray(tvec, dtype=np.float64).reshape(-1), "tvec", (3,))
        K = intrinsic_matrix(K)
        return cls(R=R, centre=-R.T @ t, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2],
                   dist=_opencv_dist(dist), image_size=image_size, name=name)

    @classmethod
    def from_rotation_centre(
        cls,
        R: np.ndarray,
        centre: np.ndarray,
        K: np.ndarray,
        dist: Sequence[float] | None = None,
        *,
        image_size: tuple[int, int] | None = None,
        name: str = "",
    ) -> "Camera":
        """From ``R`` (world->camera), the camera ``centre`` in world mm and the intrinsic matrix."""
        K = intrinsic_matrix(K)
        return cls(R=R, centre=as_float_array(centre, "centre", (3,)).ravel(), fx=K[0, 0], fy=K[1, 1],
                   cx=K[0, 2], cy=K[1, 2], dist=_opencv_dist(dist), image_size=image_size, name=name)

    # --- derived quantities ---------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def tvec(self) -> np.ndarray:
        """OpenCV translation: ``x_cam = R X + tvec``."""
        return -self.R @ self.centre

    @property
    def rvec(self) -> np.ndarray:
        return cv2.Rodrigues(self.R)[0].ravel()

    @property
    def viewing_direction(self) -> np.ndarray:
        """Unit optical axis in world coordinates."""
        return self.R[2].copy()

    def packed(self) -> np.ndarray:
        """The 21 values the Rust core takes: R row-major, centre, fx fy cx cy, k1 k2 p1 p2 k3."""
        return np.concatenate([self.R.ravel(), self.centre, [self.fx, self.fy, self.cx, self.cy], self.dist])

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        points = as_float_array(points, "points", (None, 3))
        return (points - self.centre) @ self.R.T

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``(N, 3)`` mm -> pixels ``(N, 2)`` and validity ``(N,)``.

        Valid means: in front of the camera, inside the monotonic range of the distortion
        model, and inside the image when ``image_size`` is known. Invalid pixels are NaN when
        the point is behind the camera (never mirrored), else the computed position."""
        points = np.ascontiguousarray(as_float_array(points, "points", (None, 3)))
        pixels, valid = kernels.project_points(self.packed(), points)
        if self.image_size is not None:
            w, h = self.image_size
            with np.errstate(invalid="ignore"):
                inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < w) & (pixels[:, 1] >= 0) & (pixels[:, 1] < h)
            valid = valid & inside
        return pixels, valid

    def to_dict(self) -> dict:
        return {"name": self.name, "R": self.R.tolist(), "centre_mm": self.centre.tolist(),
                "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "dist_k1_k2_p1_p2_k3": self.dist.tolist(),
                "image_size_wh": list(self.image_size) if self.image_size else None}

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        size = d.get("image_size_wh")
        return cls(R=np.array(d["R"]), centre=np.array(d["centre_mm"]), fx=d["fx"], fy=d["fy"], cx=d["cx"],
                   cy=d["cy"], dist=np.array(d["dist_k1_k2_p1_p2_k3"]), image_size=tuple(size) if size else None,
                   name=d.get("name", ""))


def intrinsic_matrix(K: Any) -> np.ndarray:
    """``K`` as a checked ``(3, 3)`` float64 intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

    Raises:
        ValueError: not 3x3 or not finite; transposed (MATLAB's ``IntrinsicMatrix`` is ``K^T``:
            the principal point in the bottom row); a bottom row other than ``[0, 0, 1]``.
    """
    K = as_float_array(K, "K", (3, 3))
    if np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-9) and abs(K[1, 0]) < 1e-9:
        return K
    if abs(K[0, 2]) < 1e-9 and abs(K[1, 2]) < 1e-9 and abs(K[2, 2] - 1) < 1e-9 and (K[2, :2] != 0).any():
        raise ValueError(f"K: looks transposed (the principal point {K[2, :2].tolist()} is in the bottom row, as in "
                         "MATLAB's IntrinsicMatrix): expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; transpose it")
    raise ValueError(f"K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")


def _opencv_dist(dist: Sequence[float] | None) -> np.ndarray:
    """OpenCV distortion (4, 5 or more values) -> (k1, k2, p1, p2, k3)."""
    if dist is None:
        return np.zeros(5)
    d = np.asarray(dist, dtype=np.float64).ravel()
    if d.size < 4:
        raise ValueError(f"dist: expected OpenCV coefficients (k1, k2, p1, p2[, k3, ...]), got {d.size} values")
    if d.size > 5 and np.any(d[5:] != 0):
        raise ValueError(f"dist: only k1, k2, p1, p2, k3 are supported; got non-zero higher terms {d[5:].tolist()}")
    out = np.zeros(5)
    out[: min(d.size, 5)] = d[:5]
    return out


@dataclass(frozen=True)
class CameraRig:
    """Ordered cameras with names and image sizes. Index by position or by name."""

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        cameras = tuple(self.cameras)
        if not cameras:
            raise ValueError("cameras: expected at least one camera, got none")
        for i, cam in enumerate(cameras):
            if not isinstance(cam, Camera):
                raise ValueError(f"cameras[{i}]: expected a Camera, got {type(cam).__name__}")
        names = [c.name for c in cameras]
        if all(names) and len(set(names)) != len(names):
            raise ValueError(f"cameras: expected unique names, got {names}")
        object.__setattr__(self, "cameras", cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            for cam in self.cameras:
                if cam.name == key:
                    return cam
            raise KeyError(f"no camera named {key!r}; cameras are {self.names}")
        return self.cameras[key]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def image_sizes(self) -> list[tuple[int, int] | None]:
        return [c.image_size for c in self.cameras]

    def packed(self) -> np.ndarray:
        """``(V, 21)`` packed cameras for the Rust core."""
        return np.stack([c.packed() for c in self.cameras])

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``(N, 3)`` -> pixels ``(V, N, 2)`` and validity ``(V, N)``."""
        results = [c.project(points) for c in self.cameras]
        return np.stack([r[0] for r in results]), np.stack([r[1] for r in results])

    def to_json(self, path: str | Path) -> None:
        """Writes the canonical JSON (see docs/cameras.md)."""
        doc = {"format": "fastervoxelpose.rig/1",
               "convention": "x_cam = R (X - centre); world mm, z up; dist = OpenCV k1 k2 p1 p2 k3",
               "cameras": [c.to_dict() for c in self.cameras]}
        Path(path).write_text(json.dumps(doc, indent=1))

    @classmethod
    def from_json(cls, path: str | Path) -> "CameraRig":
        """Reads the canonical JSON written by :meth:`to_json`."""
        doc = json.loads(Path(path).read_text())
        if doc.get("format") != "fastervoxelpose.rig/1":
            raise ValueError(f"{path}: expected format 'fastervoxelpose.rig/1', got {doc.get('format')!r}")
        return cls(tuple(Camera.from_dict(d) for d in doc["cameras"]))

