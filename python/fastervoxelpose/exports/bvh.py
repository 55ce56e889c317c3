"""BVH (animation skeletons: Blender, MotionBuilder, game engines): one file per track.

Each track gets a fixed skeleton:

* the hierarchy: the markers of :mod:`.markers` under :data:`PARENTS` (root ``Hip``; legs from
  the hips, the spine to ``Neck``, arms from the shoulders, the head joints from ``Neck`` /
  ``Nose``); a joint's parent is its nearest ancestor that the track has (joints never seen in
  the track are left out);
* the bone lengths: each bone's median length over the track;
* the rest pose (the OFFSETs, all rotations zero): the track's most typical complete frame (the one
  whose bone lengths are closest to the medians), its bone directions scaled to the median lengths.

Joint rotations are solved from the joint positions frame by frame: a joint with two or more
children present takes the rotation that best maps its rest child offsets onto the observed child
directions (Kabsch); a joint with one child the smallest rotation from its parent's that points the
child bone at the observed child; a joint without children present keeps its parent's (local
rotation 0). Forward kinematics then puts every single-child bone exactly along its observed
direction, at the fixed length. The root translates along the observed ``Hip``. A frame where a
joint is missing keeps that joint's previous local rotation (the first frames: rest); BVH has no
gaps.

Axes and units: y up (``(X, Y, Z) = (y, z, x)`` of the z-up world, as TRC), metres. Rotation
channels ``Zrotation Xrotation Yrotation`` (intrinsic Z-X-Y, degrees), the common BVH order.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..tracking.trajectories import Trajectory
from .markers import marker_set, world_to_y_up

__all__ = ["PARENTS", "BvhSkeleton", "bvh_skeleton", "solve_rotations", "write_bvh", "forward_kinematics"]

#: Marker -> parent marker (None: the root).
PARENTS: dict[str, str | None] = {
    "Hip": None,
    "RHip": "Hip", "RKnee": "RHip", "RAnkle": "RKnee", "RBigToe": "RAnkle", "RSmallToe": "RAnkle", "RHeel": "RAnkle",
    "LHip": "Hip", "LKnee": "LHip", "LAnkle": "LKnee", "LBigToe": "LAnkle", "LSmallToe": "LAnkle", "LHeel": "LAnkle",
    "Neck": "Hip", "UpperNeck": "Neck", "BottomHead": "Neck", "Head": "Neck", "Nose": "Neck",
    "LEye": "Nose", "REye": "Nose", "LEar": "Nose", "REar": "Nose",
    "RShoulder": "Neck", "RElbow": "RShoulder", "RWrist": "RElbow",
    "LShoulder": "Neck", "LElbow": "LShoulder", "LWrist": "LElbow",
}


@dataclass(frozen=True)
class BvhSkeleton:
    """A fixed skeleton: ``names`` (joint order of the file: depth first), ``parents`` (index,
    -1 for the root), ``offsets`` ``(N, 3)`` metres (y up), ``columns`` (each joint's column in
    the :class:`~.markers.MarkerSet`)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    columns: tuple[int, ...]

    def children(self, i: int) -> list[int]:
        return [k for k, p in enumerate(self.parents) if p == i]


def _tree(names: tuple[str, ...]) -> tuple[list[str], list[int]]:
    """Depth-first joint order and parent indices of the markers ``names``."""
    if "Hip" not in names:
        raise ValueError(f"BVH: the skeleton needs a 'Hip' root (or both hips), got markers {list(names)}")
    unknown = [n for n in names if n not in PARENTS]
    if unknown:
        raise ValueError(f"BVH: no place in the hierarchy for markers {unknown}")

    def parent(n: str) -> str | None:
        p = PARENTS[n]
        while p is not None and p not in names:
            p = PARENTS[p]
        return p

    order: list[str] = []
    parents: list[int] = []

    def visit(n: str, p: int) -> None:
        order.append(n)
        parents.append(p)
        me = len(order) - 1
        for child in names:
            if child != n and parent(child) == n:
                visit(child, me)
    visit("Hip", -1)
    return order, parents


def bvh_skeleton(trajectory: Trajectory) -> tuple[BvhSkeleton, np.ndarray]:
    """The fixed skeleton of a track and its positions ``(T, N, 3)`` (metres, y up, in the
    skeleton's joint order; NaN where missing). Joints the track never has are left out.

    Raises:
        ValueError: the track never has all joints at once (no rest pose), or lacks a hip.
    """
    markers = marker_set(trajectory)
    seen = np.all(np.isfinite(markers.positions), axis=-1).any(axis=0)
    order, parents = _tree(tuple(n for n, ok in zip(markers.names, seen) if ok))
    columns = tuple(markers.names.index(n) for n in order)
    xyz = world_to_y_up(markers.positions[:, columns]) / 1000.0
    bones = [(i, p) for i, p in enumerate(parents) if p >= 0]
    vectors = np.stack([xyz[:, i] - xyz[:, p] for i, p in bones], axis=1)  # (T, B, 3)
    lengths = np.linalg.norm(vectors, axis=-1)
    median = np.nanmedian(lengths, axis=0) if np.isfinite(lengths).any() else np.full(len(bones), np.nan)
    complete = np.all(np.isfinite(lengths), axis=1)
    if not complete.any() or not np.all(median > 0):
        raise ValueError(f"BVH: track {trajectory.id} has no frame with all {len(order)} joints (needed for its "
                         "rest pose)")
    deviation = np.where(complete, np.sum(np.abs(lengths / median - 1), axis=1), np.inf)
    rest = int(np.argmin(deviation))
    offsets = np.zeros((len(order), 3))
    for b, (i, _) in enumerate(bones):
        offsets[i] = vectors[rest, b] / lengths[rest, b] * median[b]
    return BvhSkeleton(tuple(order), tuple(parents), offsets, columns), xyz


def _kabsch(rest: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """The rotation R minimising sum |R rest_k - observed_k|^2 (rows are vectors)."""
    h = rest.T @ observed
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the direction ``a`` to ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:  # opposite: half a turn about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def solve_rotations(skeleton: BvhSkeleton, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations ``(T, N, 3, 3)`` and root positions ``(T, 3)`` (see the module docstring)."""
    T, N = positions.shape[:2]
    local = np.tile(np.eye(3), (T, N, 1, 1))
    root = np.zeros((T, 3))
    present = np.all(np.isfinite(positions), axis=-1)
    kids = [skeleton.children(i) for i in range(N)]
    last_root = positions[present[:, 0], 0][0] if present[:, 0].any() else np.zeros(3)
    for t in range(T):
        world = np.zeros((N, 3, 3))
        if present[t, 0]:
            last_root = positions[t, 0]
        root[t] = last_root
        for i in range(N):  # parents come first (depth-first order)
            p = skeleton.parents[i]
            parent_world = np.eye(3) if p < 0 else world[p]
            seen = [k for k in kids[i] if present[t, k]] if present[t, i] else []
            if len(seen) >= 2:
                rest = skeleton.offsets[seen] / np.linalg.norm(skeleton.offsets[seen], axis=1, keepdims=True)
                obs = positions[t, seen] - positions[t, i]
                obs /= np.linalg.norm(obs, axis=1, keepdims=True)
                if np.linalg.matrix_rank(rest, tol=1e-3) >= 2 and np.linalg.matrix_rank(obs, tol=1e-3) >= 2:
                    world[i] = _kabsch(rest, obs)
                    local[t, i] = parent_world.T @ world[i]
                    continue
                seen = seen[:1]
            if len(seen) == 1:
                k = seen[0]
                world[i] = _swing(parent_world @ skeleton.offsets[k], positions[t, k] - positions[t, i]) @ parent_world
                local[t, i] = parent_world.T @ world[i]
            else:
                local[t, i] = local[t - 1, i] if t > 0 and kids[i] else np.eye(3)
                world[i] = parent_world @ local[t, i]
    return local, root


def forward_kinematics(skeleton: BvhSkeleton, local: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Joint positions ``(T, N, 3)`` of local rotations ``(T, N, 3, 3)`` and root positions."""
    T, N = local.shape[:2]
    world = np.zeros((T, N, 3, 3))
    out = np.zeros((T, N, 3))
    for i in range(N):
        p = skeleton.parents[i]
        if p < 0:
            world[:, i] = local[:, i]
            out[:, i] = root
        else:
            world[:, i] = world[:, p] @ local[:, i]
            out[:, i] = out[:, p] + np.einsum("tab,b->ta", world[:, p], skeleton.offsets[i])
    return out


def write_bvh(path: str | Path, trajectory: Trajectory, fps: float) -> Path:
    """Writes one track as a BVH file (temporary name, then renamed). Returns the path.

    Raises:
        ValueError: ``fps`` not positive, or a track that has no rest pose (see :func:`bvh_skeleton`).
    """
    from scipy.spatial.transform import Rotation

    if not fps > 0:
        raise ValueError(f"fps: expected > 0, got {fps}")
    path = Path(path)
    skeleton, positions = bvh_skeleton(trajectory)
    local, root = solve_rotations(skeleton, positions)
    T, N = local.shape[:2]
    euler = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler("ZXY", degrees=True).reshape(T, N, 3)
    lines = ["HIERARCHY"]

    def emit(i: int, depth: int) -> None:
        pad = "  " * depth
        kind = "ROOT" if skeleton.parents[i] < 0 else "JOINT"
        lines.append(f"{pad}{kind} {skeleton.names[i]}")
        lines.append(f"{pad}{{")
        off = skeleton.offsets[i]
        lines.append(f"{pad}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" if kind == "ROOT"
                     else f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
        children = skeleton.children(i)
        for k in children:
            emit(k, depth + 1)
        if not children:  # a quarter of the incoming bone, so that viewers draw the last bone
            end = off * 0.25
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}",
                      f"{pad}  }}"])
        lines.append(f"{pad}}}")
    emit(0, 0)
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.8f}"]
    for t in range(T):
        values = list(root[t]) + [v for i in range(N) for v in euler[t, i]]
        lines.append(" ".join(f"{v:.6f}" for v in values))
    tmp = path.with_name(path.name + ".part")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path
