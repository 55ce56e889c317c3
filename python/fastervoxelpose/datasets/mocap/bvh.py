"""BVH reader (hierarchy + motion) -> :class:`~fastervoxelpose.datasets.mocap.kinematics.Motion`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .kinematics import CMU_UNIT_MM, Motion, euler_matrix


def read_bvh(path: str | Path, unit_mm: float = CMU_UNIT_MM) -> Motion:
    """Reads a BVH file. End sites become nodes named ``<parent>_end``. ``unit_mm`` is the file's
    length unit in mm (CMU conversions: 1/0.45 inch)."""
    tokens = Path(path).read_text().split()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    stack: list[int] = []
    def fail(msg: str) -> ValueError:
        return ValueError(f"{path}: {msg}")

    if not tokens or tokens[0] != "HIERARCHY":
        raise fail("expected 'HIERARCHY' at the start")
    i = 1
    while i < len(tokens) and tokens[i] != "MOTION":
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            i += 2
        elif t == "End":
            parent = stack[-1]
            names.append(names[parent] + "_end")
            parents.append(parent)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            i += 2
        elif t == "{":
            stack.append(len(names) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            try:
                offsets[-1] = [float(v) for v in tokens[i + 1:i + 4]]
            except ValueError as exc:
                raise fail(f"joint {names[-1]!r} field 'OFFSET': expected 3 numbers") from exc
            i += 4
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            channels[-1] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        else:
            raise fail(f"unexpected token {t!r} in the hierarchy")
    if i >= len(tokens):
        raise fail("lacks the 'MOTION' section")
    try:
        num_frames = int(tokens[i + 2])
        frame_time = float(tokens[i + 5])
        data = np.asarray(tokens[i + 6:], dtype=np.float64)
    except (ValueError, IndexError) as exc:
        raise fail("field 'Frames'/'Frame Time' or the motion numbers are malformed") from exc
    width = sum(len(c) for c in channels)
    if data.size != num_frames * width:
        raise fail(f"motion: expected {num_frames} frames x {width} channels, got {data.size} numbers")
    data = data.reshape(num_frames, width)
    N = len(names)
    rotations = np.broadcast_to(np.eye(3), (num_frames, N, 3, 3)).copy()
    root_positions = np.zeros((num_frames, 3))
    col = 0
    for j, ch in enumerate(channels):
        pos = [k for k, c in enumerate(ch) if c.lower().endswith("position")]
        rot = [k for k, c in enumerate(ch) if c.lower().endswith("rotation")]
        if pos:
            if parents[j] != -1 or len(pos) != 3:
                raise fail(f"joint {names[j]!r}: position channels are supported on the root only")
            order = [ch[k][0].lower() for k in pos]
            for k, axis in zip(pos, order):
                root_positions[:, "xyz".index(axis)] = data[:, col + k]
        if rot:
            axes = "".join(ch[k][0].lower() for k in rot)
            rotations[:, j] = euler_matrix(axes, data[:, [col + k for k in rot]])
        col += len(ch)
    return Motion(names, np.asarray(parents), np.asarray(offsets), rotations, root_positions,
                  own_frame_offsets=False, unit_mm=unit_mm, frame_time=frame_time, source=str(path))
