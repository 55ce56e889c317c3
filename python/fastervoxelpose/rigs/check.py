"""A sanity report for a camera rig and its capture space, with warnings for the convention
mistakes people make (docs/METHOD.md §1, §16): a y-up or y-down world left unconverted (cameras below
the floor), ``R`` given camera->world or ``T`` given as the OpenCV translation (cameras facing
away from the space), a space no camera sees, metres/centimetres where mm are expected, a
principal point outside the image or width and height swapped. ``errors`` are the problems no 3D
estimate survives: ``fastervoxelpose infer`` stops on them.

``check_rig(rig, space).text()`` gives a human-readable summary; the report's fields are numbers
for tests and tools.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..core.cameras import CameraRig
from ..core.space import Space

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CameraSummary:
    name: str
    centre_mm: np.ndarray
    viewing_direction: np.ndarray
    distance_to_space_mm: float
    angle_to_space_deg: float          # between the optical axis and the ray to the space centre
    space_centre_in_image: bool | None  # None when the image size is unknown


@dataclass(frozen=True)
class RigReport:
    cameras: list[CameraSummary]
    seen_by_2: float | None            # share of the space's sample points seen by >= 2 cameras
    seen_by_1: float | None
    space: Space                       # the capture space checked (the given one or the default box)
    warnings: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)  # problems no 3D estimate survives (infer stops)

    def text(self) -> str:
        lines = [f"{'camera':>10} {'centre (mm)':>26} {'viewing dir':>20} {'dist m':>7} {'off-axis':>8}"]
        for c in self.cameras:
            x, y, z = c.centre_mm
            dx, dy, dz = c.viewing_direction
            lines.append(f"{c.name:>10} {x:8.0f} {y:8.0f} {z:8.0f} {dx:6.2f} {dy:6.2f} {dz:6.2f} "
                         f"{c.distance_to_space_mm / 1000:7.2f} {c.angle_to_space_deg:7.1f}°")
        if self.seen_by_2 is not None and self.seen_by_1 is not None:
            lines.append(f"capture space seen by >= 2 cameras: {100 * self.seen_by_2:.1f} % "
                         f"(>= 1: {100 * self.seen_by_1:.1f} %)")
        lines += [f"ERROR: {e}" for e in self.errors]
        lines += [f"WARNING: {w}" for w in self.warnings] or ([] if self.errors else ["no warnings"])
        return "\n".join(lines)


def check_rig(rig: CameraRig, space: Space | None = None, floor_z_mm: float = 0.0,
              samples_per_axis: tuple[int, int, int] = (16, 16, 5), min_coverage: float = 0.5) -> RigReport:
    """Summarises ``rig`` against ``space`` (default: a 1 m high box over the cameras' footprint)
    and lists warnings (probably wrong) and errors (no 3D estimate can be right: fewer than two
    cameras, centres in metres, a principal point outside the image or width and height
    swapped, a space no two cameras see). Coverage counts sample points (a grid over the space)
    that project inside the image, in front of the camera, in each view; it needs image sizes.
    The unit is judged before the rotations: a rig in metres also looks away from a space in mm."""
    warnings: list[str] = []
    errors: list[str] = []
    centres = np.stack([c.centre for c in rig])
    if len(rig) < 2:
        errors.append(f"the rig has {len(rig)} camera: 3D poses need at least 2 views of each person")
    if space is None:
        lo, hi = centres[:, :2].min(0), centres[:, :2].max(0)
        size = np.maximum(hi - lo, 1.0)
        space = Space((float(size[0]), float(size[1]), 2000.0),
                      (float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), floor_z_mm + 1000.0), (2, 2, 2))
    target = np.asarray(space.center_mm)
    dists_all = np.linalg.norm(centres - target, axis=1)
    spread = float(np.linalg.norm(centres - centres.mean(0), axis=1).max()) if len(rig) > 1 else float(dists_all.max())
    scale = max(float(np.median(dists_all)), spread)
    unit = None
    if len(rig) > 1 and spread < 50:
        unit = "metres"
        errors.append(f"the cameras are within {spread:.2f} units of each other: the centres look like metres; ours "
                      "are mm (x1000)")
    elif scale < 50:
        unit = "metres"
        errors.append(f"cameras are {scale:.2f} units from the space: looks like metres; ours is mm (x1000)")
    elif scale < 500:
        unit = "centimetres"
        warnings.append(f"cameras are {scale:.0f} units from the space: looks like centimetres; ours is mm (x10)")
    elif scale > 200_000:
        warnings.append(f"cameras are {scale / 1000:.0f} m from the space: too far for mm, or a wrong unit")
    if max(space.size_mm) < 50 and scale >= 500:
        errors.append(f"space size {space.size_mm} looks like metres; ours is mm")
    cams = []
    for c in rig:
        ray = target - c.centre
        dist = float(np.linalg.norm(ray))
        angle = float(np.degrees(np.arccos(np.clip(ray @ c.viewing_direction / max(dist, 1e-9), -1, 1))))
        in_image = None
        if c.image_size is not None:
            _, ok = c.project(target[None])
            in_image = bool(ok[0])
        cams.append(CameraSummary(c.name, c.centre.copy(), c.viewing_direction, dist, angle, in_image))
        label = c.name or f"#{len(cams) - 1}"
        if c.image_size is not None:
            errors.extend(_principal_point_errors(c.cx, c.cy, c.image_size, label))
        if unit is not None:
            continue  # the unit explains the directions; rotation hints would mislead
        if c.centre[2] < floor_z_mm:
            warnings.append(f"camera {label} is below the floor (z = {c.centre[2]:.0f} mm): is the world "
                            "y-up or y-down? ours is z-up (convert as docs/cameras.md shows)")
        if angle > 90:
            R_t = c.R.T[2]  # the optical axis if R were given camera->world
            hint = (" (R looks transposed: with R^T it would face the space)"
                    if np.degrees(np.arccos(np.clip(ray @ R_t / max(dist, 1e-9), -1, 1))) < 60 else
                    " (R camera->world instead of world->camera, or T the OpenCV translation instead of the centre?)")
            warnings.append(f"camera {label} faces away from the capture space: {angle:.0f} deg off-axis{hint}")
        elif in_image is False and angle > 10:
            warnings.append(f"camera {label}: the capture-space centre falls outside its image")
    if unit is None and all(c.angle_to_space_deg > 90 for c in cams):
        errors.append("every camera faces away from the capture space (R given camera->world instead of "
                      "world->camera, or T the OpenCV translation instead of the centre?)")
    seen2 = seen1 = None
    if all(c.image_size is not None for c in rig):
        count = seen_counts(rig, space, samples_per_axis)
        seen2, seen1 = float(np.mean(count >= 2)), float(np.mean(count >= 1))
        if seen1 == 0:
            errors.append("no camera sees any part of the capture space: check the space centre/size, the units "
                          "and the camera rotations")
        elif seen2 == 0 and len(rig) >= 2:
            errors.append("no part of the capture space is seen by 2 cameras (3D needs two views): check the space "
                          "centre/size and the camera rotations")
        elif seen2 < min_coverage:
            warnings.append(f"only {100 * seen2:.0f} % of the capture space is seen by >= 2 cameras "
                            "(3D needs two views): shrink or move the space")
    else:
        warnings.append("coverage not measured: some cameras lack an image_size")
    for e in errors:
        log.warning("rig check: %s", e)
    for w in warnings:
        log.warning("rig check: %s", w)
    return RigReport(cams, seen2, seen1, space, warnings, errors)


def _principal_point_errors(cx: float, cy: float, image_size: tuple[int, int], label: str) -> list[str]:
    """A principal point outside the image (a wrong image size, or a transposed K with cx = cy =
    0), or one that sits where the centre of the image would be with width and height swapped."""
    w, h = image_size
    if not (0 < cx < w and 0 < cy < h):
        swapped = 0 < cx < h and 0 < cy < w
        return [f"camera {label}: the principal point ({cx:.0f}, {cy:.0f}) lies outside its {w} x {h} image: "
                + ("width and height swapped?" if swapped else "a wrong image size, or a transposed K?")]
    off = abs(cx - w / 2) / w + abs(cy - h / 2) / h
    off_swapped = abs(cx - h / 2) / h + abs(cy - w / 2) / w
    if w != h and off_swapped < 0.1 and off > 0.25:
        return [f"camera {label}: the image size looks swapped: the principal point ({cx:.0f}, {cy:.0f}) is the "
                f"centre of a {h} x {w} image, not of the {w} x {h} given (width first)"]
    return []


def seen_counts(rig: CameraRig, space: Space, samples_per_axis: tuple[int, int, int]) -> np.ndarray:
    """How many cameras see each point of a grid over ``space`` (its bounds included), ``(X, Y,
    Z)`` integers of ``samples_per_axis``: in front of the camera and inside its image (image sizes
    needed)."""
    missing = [c.name or str(i) for i, c in enumerate(rig) if c.image_size is None]
    if missing:
        raise ValueError(f"rig: coverage needs every camera's image size, cameras {missing} have none")
    axes = [np.linspace(space.bounds_mm[0, a], space.bounds_mm[1, a], samples_per_axis[a]) for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return np.sum([c.project(pts)[1] for c in rig], axis=0, dtype=np.int64).reshape(tuple(samples_per_axis))
