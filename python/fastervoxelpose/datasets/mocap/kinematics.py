"""A kinematic tree with per-frame local rotations, and batched forward kinematics.

Both BVH and ASF/AMC become a :class:`Motion`: nodes with a parent, a rest ``offset`` (mocap
units) and per-frame local rotations ``(F, N, 3, 3)``. A node's position is its parent's position
plus ``G @ offset`` where ``G`` is the global rotation of the parent (BVH: an offset is fixed in
the parent's frame) or of the node itself (ASF: a bone's own rotation turns the bone).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: CMU mocap length unit: ASF ``:units length 0.45`` = lengths in 1/0.45 inch, used by the CMU
#: BVH conversions too (femur ~ 7.2 units = 0.40 m).
CMU_UNIT_MM = 25.4 / 0.45

#: Mocap world (y up, character facing +z at rest) -> ours (z up): (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """``(...,)`` angles in degrees -> ``(..., 3, 3)`` rotations about x, y or z."""
    a = np.deg2rad(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    if axis == "x":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    elif axis == "z":
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    else:
        raise ValueError(f"axis: expected x, y or z, got {axis!r}")
    return np.moveaxis(np.array(m), (0, 1), (-2, -1))


def euler_matrix(axes: str, degrees: np.ndarray) -> np.ndarray:
    """Composes ``R = R_axes[0] @ R_axes[1] @ ...`` from ``(..., len(axes))`` angles (degrees): the
    BVH channel order (``"zyx"`` for ``Zrotation Yrotation Xrotation``)."""
    degrees = np.asarray(degrees, dtype=np.float64)
    R = np.broadcast_to(np.eye(3), degrees.shape[:-1] + (3, 3)).copy()
    for i, ax in enumerate(axes):
        R = R @ axis_rotation(ax, degrees[..., i])
    return R


@dataclass
class Motion:
    """A mocap trial: ``names`` ``(N,)``, ``parents`` (-1 for the root), ``offsets`` ``(N, 3)``,
    ``rotations`` ``(F, N, 3, 3)`` local, ``root_positions`` ``(F, 3)``, all in mocap units with the
    mocap's y-up world; ``own_frame_offsets`` is True for ASF-style bones; ``unit_mm`` converts."""

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    rotations: np.ndarray
    root_positions: np.ndarray
    own_frame_offsets: bool
    unit_mm: float
    frame_time: float
    source: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"{self.source}: no joint {name!r}; joints are {self.names}") from None

    def forward_kinematics(self, frames: slice | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Node positions ``(F, N, 3)`` in mm and global rotations ``(F, N, 3, 3)``, both in our
        z-up world (``Y_UP_TO_Z_UP`` applied)."""
        rot = self.rotations if frames is None else self.rotations[frames]
        root = self.root_positions if frames is None else self.root_positions[frames]
        F, N = rot.shape[:2]
        G = np.empty_like(rot)
        P = np.empty((F, N, 3))
        for j in range(N):
            p = self.parents[j]
            if p < 0:
                G[:, j] = rot[:, j]
                P[:, j] = root + self.offsets[j]
                continue
            G[:, j] = G[:, p] @ rot[:, j]
            frame = G[:, j] if self.own_frame_offsets else G[:, p]
            P[:, j] = P[:, p] + frame @ self.offsets[j]
        P = P * self.unit_mm @ Y_UP_TO_Z_UP.T
        G = Y_UP_TO_Z_UP @ G @ Y_UP_TO_Z_UP.T
        return P, G
