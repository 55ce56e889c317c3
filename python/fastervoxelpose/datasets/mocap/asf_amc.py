"""Acclaim ASF (skeleton) + AMC (motion) reader, the CMU mocap format.

A bone has a rest ``direction`` and ``length`` (in the global frame), an ``axis`` (Euler angles
and order) defining its local frame ``C`` and degrees of freedom ``dof`` with optional
``limits``. Its global rotation is ``M = M_parent C R(dof) C^-1`` and its end is its start plus
``M length direction``; the root moves by ``TX TY TZ`` and turns by ``C_root R(RX RY RZ) C_root^-1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .kinematics import Motion, euler_matrix


@dataclass
class AsfBone:
    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray        # C, 3x3
    dofs: list[str] = field(default_factory=list)
    limits: list[tuple[float, float]] = field(default_factory=list)


@dataclass
class AsfSkeleton:
    bones: dict[str, AsfBone]
    children: dict[str, list[str]]
    root_axis: np.ndarray
    root_order: list[str]
    length_unit: float       # :units length (CMU: 0.45 -> 1/0.45 inch)
    source: str = ""

    @property
    def unit_mm(self) -> float:
        return 25.4 / self.length_unit

    def topological(self) -> list[tuple[str, str]]:
        """``(bone, parent)`` pairs, parents first (the root's parent is "")."""
        out, stack = [], [("root", "")]
        while stack:
            name, parent = stack.pop(0)
            if name != "root":
                out.append((name, parent))
            stack.extend((c, name) for c in self.children.get(name, []))
        return out


def _axis_matrix(values: list[str], path: str | Path, where: str) -> np.ndarray:
    try:
        angles = np.array([float(v) for v in values[:3]])
    except ValueError as exc:
        raise ValueError(f"{path}: {where} field 'axis': expected 3 angles and an order") from exc
    order = values[3].lower() if len(values) > 3 else "xyz"
    # order "XYZ": rotate about x first, then y, then z -> R = Rz Ry Rx
    return euler_matrix(order[::-1], angles[["xyz".index(a) for a in order[::-1]]])


def read_asf(path: str | Path) -> AsfSkeleton:
    lines = [ln.split("#")[0].strip() for ln in Path(path).read_text().splitlines()]
    lines = [ln for ln in lines if ln]
    bones: dict[str, AsfBone] = {}
    children: dict[str, list[str]] = {}
    root_order, unit = ["tx", "ty", "tz", "rx", "ry", "rz"], 1.0
    root_axis_order, root_orientation = "xyz", [0.0, 0.0, 0.0]
    section = ""
    cur: dict[str, Any] | None = None
    for ln in lines:
        if ln.startswith(":"):
            parts = ln.split()
            section = parts[0][1:]
            continue
        parts = ln.split()
        if section == "units" and parts[0] == "length":
            unit = float(parts[1])
        elif section == "root":
            if parts[0] == "order":
                root_order = [p.lower() for p in parts[1:]]
            elif parts[0] == "axis":
                root_axis_order = parts[1].lower()
            elif parts[0] == "orientation":
                root_orientation = [float(v) for v in parts[1:4]]
        elif section == "bonedata":
            if parts[0] == "begin":
                cur = {"limits": []}
            elif parts[0] == "end":
                if cur is None or "name" not in cur:
                    raise ValueError(f"{path}: a bone in :bonedata lacks field 'name'")
                for key in ("direction", "length", "axis"):
                    if key not in cur:
                        raise ValueError(f"{path}: bone {cur['name']!r} lacks field {key!r}")
                d = np.asarray(cur["direction"], dtype=np.float64)
                bones[cur["name"]] = AsfBone(cur["name"], d / np.linalg.norm(d), float(cur["length"]),
                                             _axis_matrix(cur["axis"], path, f"bone {cur['name']!r}"),
                                             cur.get("dof", []), cur["limits"])
                cur = None
            elif cur is not None:
                if parts[0] == "name":
                    cur["name"] = parts[1]
                elif parts[0] == "direction":
                    cur["direction"] = [float(v) for v in parts[1:4]]
                elif parts[0] == "length":
                    cur["length"] = parts[1]
                elif parts[0] == "axis":
                    cur["axis"] = parts[1:]
                elif parts[0] == "dof":
                    cur["dof"] = [p.lower() for p in parts[1:]]
                elif parts[0] == "limits" or ln.startswith("("):
                    text = ln[len("limits"):] if parts[0] == "limits" else ln
                    lo, hi = text.strip().strip("()").split()
                    cur["limits"].append((float(lo), float(hi)))
        elif section == "hierarchy":
            if parts[0] in ("begin", "end"):
                continue
            children[parts[0]] = parts[1:]
    if not bones:
        raise ValueError(f"{path}: lacks the ':bonedata' section")
    root_axis = _axis_matrix([str(v) for v in root_orientation] + [root_axis_order], path, "root")
    for parent, kids in children.items():
        for k in kids:
            if k not in bones:
                raise ValueError(f"{path}: :hierarchy names bone {k!r} that :bonedata lacks")
    return AsfSkeleton(bones, children, root_axis, root_order, unit, str(path))


def read_amc(path: str | Path, skeleton: AsfSkeleton) -> Motion:
    """AMC motion for ``skeleton`` -> :class:`Motion` with nodes ``root`` and one per bone (the
    node's position is the bone's **end**)."""
    order = skeleton.topological()
    names = ["root"] + [b for b, _ in order]
    index = {n: i for i, n in enumerate(names)}
    frames: list[dict[str, list[float]]] = []
    for ln in Path(path).read_text().splitlines():
        ln = ln.strip()
        if not ln or ln.startswith("#") or ln.startswith(":"):
            continue
        parts = ln.split()
        if len(parts) == 1 and parts[0].isdigit():
            frames.append({})
            continue
        if not frames:
            raise ValueError(f"{path}: values before the first frame number")
        try:
            frames[-1][parts[0]] = [float(v) for v in parts[1:]]
        except ValueError as exc:
            raise ValueError(f"{path}: frame {len(frames)} field {parts[0]!r}: expected numbers") from exc
    F, N = len(frames), len(names)
    if F == 0:
        raise ValueError(f"{path}: holds no frames")
    rotations = np.broadcast_to(np.eye(3), (F, N, 3, 3)).copy()
    root_positions = np.zeros((F, 3))
    offsets = np.zeros((N, 3))
    parents = np.full(N, -1)
    # root
    root = np.array([f.get("root", [0.0] * 6) for f in frames])
    if root.shape[1] != len(skeleton.root_order):
        raise ValueError(f"{path}: field 'root': expected {len(skeleton.root_order)} values")
    angles = np.zeros((F, 3))
    for k, ch in enumerate(skeleton.root_order):
        if ch.startswith("t"):
            root_positions[:, "xyz".index(ch[1])] = root[:, k]
        else:
            angles[:, "xyz".index(ch[1])] = root[:, k]
    C = skeleton.root_axis
    rotations[:, 0] = C @ euler_matrix("zyx", angles[:, ::-1]) @ C.T
    for bone_name, parent in order:
        j = index[bone_name]
        bone = skeleton.bones[bone_name]
        parents[j] = index[parent]
        offsets[j] = bone.length * bone.direction
        if not bone.dofs:
            continue
        values = np.array([f.get(bone_name, [0.0] * len(bone.dofs)) for f in frames])
        if values.shape[1] != len(bone.dofs):
            raise ValueError(f"{path}: field {bone_name!r}: expected {len(bone.dofs)} values ({bone.dofs})")
        angles = np.zeros((F, 3))
        for k, dof in enumerate(bone.dofs):
            if dof.startswith("r"):
                angles[:, "xyz".index(dof[1])] = values[:, k]
        R = euler_matrix("zyx", angles[:, ::-1])
        rotations[:, j] = bone.axis @ R @ bone.axis.T
    # A bone's rotation relative to its parent: M_j = M_p @ (C R C^-1).
    return Motion(names, parents, offsets, rotations, root_positions, own_frame_offsets=True,
                  unit_mm=skeleton.unit_mm, frame_time=1.0 / 120.0, source=str(path))
