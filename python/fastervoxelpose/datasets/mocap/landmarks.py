"""Mocap joints -> anatomical landmarks -> ``panoptic15`` / ``coco17``, canonicalised.

The mapping (documented here, tested against the CMU files). Positions are those of the mocap
nodes; BVH nodes sit at the **start** of a segment, ASF nodes at the **end** of a bone:

============  ======================  ======================  ===================
landmark      ASF/AMC (bone end)      BVH (CMU, fairmotion)   BVH (CMU, cgspeed)
============  ======================  ======================  ===================
pelvis        root                    Hips                    Hips
l_hip         lhipjoint               LeftUpLeg               LeftHip
l_knee        lfemur                  LeftLeg                 LeftKnee
l_ankle       ltibia                  LeftFoot                LeftAnkle
l_toe         lfoot                   LeftToeBase             LeftToe
neck          lowerneck               Neck1                   Neck
head_base     upperneck               Head                    Head
head_top      head                    Head_end                Head_end
l_shoulder    lclavicle               LeftArm                 LeftShoulder
l_elbow       lhumerus                LeftForeArm             LeftElbow
l_wrist       lradius                 LeftHand                LeftWrist
============  ======================  ======================  ===================

(and the same for the right side). The face is not captured: nose, eyes and ears are placed in
the head segment's frame (``head`` bone / ``Head`` node rotation; at rest the CMU character faces
+z, y up, left +x), at fixed offsets scaled by the subject's head length ``h = |head_top -
head_base|`` (about 100 mm in CMU): ears ``0.2 h`` up, ``0.75 h`` to the side; eyes ``0.65 h`` up,
``0.85 h`` forward, ``0.32 h`` to the side; nose ``0.5 h`` up, ``1.1 h`` forward. These match the
Panoptic-derived COCO poses (nose 10-12 cm in front of the ear midpoint, ears 15 cm apart, eyes
6-7 cm apart) within about 2 cm.

Output joints: panoptic15 ``neck`` = landmark neck (the base of the upper neck, a few cm above the
shoulders as in Panoptic), ``mid_hip`` = mean of the hip joints; coco17 copies the named landmarks.

Canonical form: z up, the pelvis at x = y = 0, feet on the floor (the lowest of ``ankle - 80 mm``
and ``toe - 20 mm`` at z = 0, per frame), and optionally facing +y (hip line along -x).
"""

from __future__ import annotations

import numpy as np

from ...core.skeletons import get_skeleton
from .kinematics import Motion

LANDMARKS: tuple[str, ...] = (
    "pelvis", "l_hip", "l_knee", "l_ankle", "l_toe", "r_hip", "r_knee", "r_ankle", "r_toe",
    "neck", "head_base", "head_top", "nose", "l_eye", "r_eye", "l_ear", "r_ear",
    "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")
L = {n: i for i, n in enumerate(LANDMARKS)}
PARENTS: tuple[int, ...] = tuple(L[p] if p else -1 for p in (
    "", "pelvis", "l_hip", "l_knee", "l_ankle", "pelvis", "r_hip", "r_knee", "r_ankle",
    "pelvis", "neck", "head_base", "head_base", "head_base", "head_base", "head_base", "head_base",
    "neck", "l_shoulder", "l_elbow", "neck", "r_shoulder", "r_elbow"))
FLIP: tuple[int, ...] = tuple(L[n.replace("l_", "#").replace("r_", "l_").replace("#", "r_")] if n[:2] in ("l_", "r_")
                              else L[n] for n in LANDMARKS)

_MAPS: dict[str, dict[str, str]] = {
    "asf": {"pelvis": "root", "l_hip": "lhipjoint", "l_knee": "lfemur", "l_ankle": "ltibia", "l_toe": "lfoot",
            "r_hip": "rhipjoint", "r_knee": "rfemur", "r_ankle": "rtibia", "r_toe": "rfoot",
            "neck": "lowerneck", "head_base": "upperneck", "head_top": "head", "l_shoulder": "lclavicle",
            "l_elbow": "lhumerus", "l_wrist": "lradius", "r_shoulder": "rclavicle", "r_elbow": "rhumerus",
            "r_wrist": "rradius", "_head_frame": "head"},
    "bvh_fairmotion": {"pelvis": "Hips", "l_hip": "LeftUpLeg", "l_knee": "LeftLeg", "l_ankle": "LeftFoot",
                       "l_toe": "LeftToeBase", "r_hip": "RightUpLeg", "r_knee": "RightLeg", "r_ankle": "RightFoot",
                       "r_toe": "RightToeBase", "neck": "Neck1", "head_base": "Head", "head_top": "Head_end",
                       "l_shoulder": "LeftArm", "l_elbow": "LeftForeArm", "l_wrist": "LeftHand",
                       "r_shoulder": "RightArm", "r_elbow": "RightForeArm", "r_wrist": "RightHand",
                       "_head_frame": "Head"},
    "bvh_cgspeed": {"pelvis": "Hips", "l_hip": "LeftHip", "l_knee": "LeftKnee", "l_ankle": "LeftAnkle",
                    "l_toe": "LeftToe", "r_hip": "RightHip", "r_knee": "RightKnee", "r_ankle": "RightAnkle",
                    "r_toe": "RightToe", "neck": "Neck", "head_base": "Head", "head_top": "Head_end",
                    "l_shoulder": "LeftShoulder", "l_elbow": "LeftElbow", "l_wrist": "LeftWrist",
                    "r_shoulder": "RightShoulder", "r_elbow": "RightElbow", "r_wrist": "RightWrist",
                    "_head_frame": "Head"},
}

#: Face offsets in units of head length, in the head frame (up, forward, left).
FACE_OFFSETS = {"nose": (0.5, 1.1, 0.0), "l_eye": (0.65, 0.85, 0.32), "r_eye": (0.65, 0.85, -0.32),
                "l_ear": (0.2, 0.0, 0.75), "r_ear": (0.2, 0.0, -0.75)}
#: The CMU rest frame in our z-up world: up, forward (mocap +z), left (mocap +x).
_REST_UP, _REST_FORWARD, _REST_LEFT = np.array([0, 0, 1.0]), np.array([0, -1.0, 0]), np.array([1.0, 0, 0])


def joint_map(motion: Motion) -> dict[str, str]:
    """The landmark -> mocap node table that fits ``motion``'s joint names."""
    for name, table in _MAPS.items():
        if all(v in motion.names for v in table.values()):
            return table
    raise ValueError(f"{motion.source}: joint names match no known mocap skeleton "
                     f"({', '.join(_MAPS)}); joints are {motion.names}")


def restore_cmu_thorax(motion: Motion) -> Motion:
    """The CMU BVH conversions drop the ASF ``thorax`` bone: the neck and clavicles hang at zero
    offset from the upper-back node, which makes the trunk about 12 cm short (measured on subject
    01: BVH vs ASF/AMC). This gives those zero offsets the upper-back node's own offset (the two
    spine segments and the thorax are within 2 % of one length in CMU skeletons). Returns a copy;
    ASF motions and BVHs without the gap come back unchanged."""
    if motion.own_frame_offsets:
        return motion
    offsets = motion.offsets.copy()
    for chest in ("Spine1", "Chest2"):
        if chest not in motion.names:
            continue
        c = motion.index(chest)
        kids = [j for j in range(len(motion.names)) if motion.parents[j] == c]
        if kids and all(np.allclose(offsets[j], 0) for j in kids):
            for j in kids:
                offsets[j] = offsets[c]
    return Motion(motion.names, motion.parents, offsets, motion.rotations, motion.root_positions,
                  motion.own_frame_offsets, motion.unit_mm, motion.frame_time, motion.source)


def landmarks_from_motion(motion: Motion, frames: slice | np.ndarray | None = None,
                          fix_thorax: bool = True) -> np.ndarray:
    """Forward kinematics -> ``(F, 23, 3)`` landmarks (:data:`LANDMARKS`) in mm, z up, not
    canonicalised. ``fix_thorax`` applies :func:`restore_cmu_thorax` to BVH input."""
    table = joint_map(motion)
    if fix_thorax:
        motion = restore_cmu_thorax(motion)
    P, G = motion.forward_kinematics(frames)
    out = np.empty((P.shape[0], len(LANDMARKS), 3))
    for name, node in table.items():
        if not name.startswith("_"):
            out[:, L[name]] = P[:, motion.index(node)]
    Rh = G[:, motion.index(table["_head_frame"])]
    base = out[:, L["head_base"]]
    h = np.linalg.norm(out[:, L["head_top"]] - base, axis=-1, keepdims=True)
    for name, (u, f, l) in FACE_OFFSETS.items():
        local = u * _REST_UP + f * _REST_FORWARD + l * _REST_LEFT
        out[:, L[name]] = base + h * (Rh @ local)
    return out


def canonicalise(landmarks: np.ndarray, face_forward: bool = False) -> np.ndarray:
    """Pelvis at x = y = 0, feet on the floor (see the module docstring), optionally rotated about
    z to face +y. ``(..., 23, 3)`` in, a new array out."""
    p = np.array(landmarks, dtype=np.float64, copy=True)
    if face_forward:
        hip = p[..., L["l_hip"], :2] - p[..., L["r_hip"], :2]
        angle = np.arctan2(hip[..., 1], hip[..., 0])  # rotate the hip line to -x (angle pi)
        a = np.pi - angle
        c, s = np.cos(a), np.sin(a)
        x, y = p[..., 0] - p[..., L["pelvis"]:L["pelvis"] + 1, 0], p[..., 1] - p[..., L["pelvis"]:L["pelvis"] + 1, 1]
        p[..., 0], p[..., 1] = c[..., None] * x - s[..., None] * y, s[..., None] * x + c[..., None] * y
    p[..., :2] -= p[..., L["pelvis"]:L["pelvis"] + 1, :2]
    feet = np.concatenate([p[..., [L["l_ankle"], L["r_ankle"]], 2] - 80.0,
                           p[..., [L["l_toe"], L["r_toe"]], 2] - 20.0], axis=-1)
    p[..., 2] -= feet.min(axis=-1, keepdims=True)
    return p


def landmarks_to_skeleton(landmarks: np.ndarray, skeleton: str) -> np.ndarray:
    """``(..., 23, 3)`` landmarks -> ``(..., J, 3)`` joints of ``panoptic15`` or ``coco17``."""
    sk = get_skeleton(skeleton)
    if sk.name not in ("panoptic15", "coco17"):
        raise ValueError(f"skeleton: expected 'panoptic15' or 'coco17', got {sk.name!r}")
    idx, out = [], np.empty(landmarks.shape[:-2] + (sk.num_joints, 3))
    for j, name in enumerate(sk.joints):
        if name == "mid_hip":
            out[..., j, :] = (landmarks[..., L["l_hip"], :] + landmarks[..., L["r_hip"], :]) / 2
        else:
            out[..., j, :] = landmarks[..., L[name], :]
        idx.append(j)
    return out
