"""A pose prior from real motion capture, with augmentation that keeps poses plausible.

:func:`load_cmu_poses` reads every BVH and ASF/AMC trial of a folder into canonical landmarks
(:mod:`.landmarks`); :class:`PosePrior` samples from them with augmentation:

* **joint-angle perturbation** of hips, knees (about the hinge axis only), spine, neck, shoulders
  and elbows (hinge), each kept only when the result is within anatomical limits
  (:func:`within_limits`: knee and elbow flexion 0-155 deg with the knee bending backwards, hip
  flexion <= 125 deg and extension <= 35 deg, abduction <= 60 deg, the head within 75 deg of
  the trunk axis); a joint whose perturbation breaks a limit keeps its mocap angle;
* **body-size scaling** (overall 0.85-1.15, limb proportions +-5 %);
* **mirroring** (x -> -x with left/right swapped);
* **variants** the walking/hopping trials lack: bending forward at the hips, reaching with one
  arm, crouching (pelvis lowered with the feet fixed; knees solved by two-bone IK).

All operations are vectorised over a batch ``(B, 23, 3)`` and re-canonicalise the result.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .asf_amc import read_amc, read_asf
from .bvh import read_bvh
from .landmarks import FLIP, LANDMARKS, PARENTS, L, canonicalise, landmarks_from_motion, landmarks_to_skeleton

log = logging.getLogger(__name__)

_CHILDREN: list[list[int]] = [[c for c, p in enumerate(PARENTS) if p == j] for j in range(len(LANDMARKS))]


def subtree(joint: int) -> list[int]:
    """``joint`` and all its descendants in the landmark tree."""
    out, stack = [], [joint]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(_CHILDREN[j])
    return out


def load_cmu_poses(folder: str | Path, stride: int = 4, exclude: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Every ``*.bvh`` and ``*.amc`` (with its subject's ``<subject>.asf``) under ``folder`` ->
    ``{trial: (F, 23, 3)}`` canonical landmarks, every ``stride``-th frame (120 fps -> 30 fps
    with 4). ``exclude`` names trials (file stems, e.g. ``"131_03"``) to leave out, e.g. for a
    held-out test trial. The first BVH frame of the CMU conversions is a rest pose and is dropped."""
    folder = Path(folder)
    out: dict[str, np.ndarray] = {}
    for path in sorted(folder.rglob("*.bvh")):
        if path.stem in exclude:
            continue
        motion = read_bvh(path)
        out[f"{path.parent.name}/{path.stem}.bvh"] = canonicalise(landmarks_from_motion(motion, slice(1, None, stride)))
    for path in sorted(folder.rglob("*.amc")):
        if path.stem in exclude:
            continue
        asf = path.with_name(path.stem.split("_")[0] + ".asf")
        if not asf.exists():
            raise ValueError(f"{path}: no skeleton file {asf.name} beside it")
        motion = read_amc(path, read_asf(asf))
        out[f"{path.parent.name}/{path.stem}.amc"] = canonicalise(landmarks_from_motion(motion, slice(0, None, stride)))
    if not out:
        raise ValueError(f"{folder}: holds no .bvh or .amc trials")
    return out


# --- geometry helpers ---------------------------------------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-9)


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(B, 3)`` axes, ``(B,)`` radians -> ``(B, 3, 3)`` (Rodrigues)."""
    k = _unit(axis)
    K = np.zeros(k.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    a = np.asarray(angle)[..., None, None]
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def _rotate_about(p: np.ndarray, joints: list[int], pivot: np.ndarray, R: np.ndarray) -> np.ndarray:
    out = p.copy()
    out[:, joints] = np.einsum("bij,bnj->bni", R, p[:, joints] - pivot[:, None]) + pivot[:, None]
    return out


def _body_frame(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pose: left (hip line), up (pelvis -> neck, made orthogonal), forward = left x up."""
    left = _unit(p[:, L["l_hip"]] - p[:, L["r_hip"]])
    up = p[:, L["neck"]] - p[:, L["pelvis"]]
    up = _unit(up - np.sum(up * left, -1, keepdims=True) * left)
    return left, up, np.cross(left, up)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), -1), -1.0, 1.0)))


def within_limits(p: np.ndarray) -> np.ndarray:
    """``(B, 23, 3)`` landmarks -> ``(B,)`` bool: the anatomical limits of the module docstring."""
    left, up, fwd = _body_frame(p)
    ok = np.ones(p.shape[0], dtype=bool)
    for s, side in (("l", 1.0), ("r", -1.0)):
        hip, knee, ankle = p[:, L[f"{s}_hip"]], p[:, L[f"{s}_knee"]], p[:, L[f"{s}_ankle"]]
        thigh, shin = knee - hip, ankle - knee
        ok &= _angle(thigh, shin) <= 155.0
        bend = np.sum(np.cross(thigh, shin) * left, -1) / np.maximum(
            np.linalg.norm(thigh, axis=-1) * np.linalg.norm(shin, axis=-1), 1e-9)
        ok &= bend >= -np.sin(np.radians(10.0))            # no hyperextension beyond 10 deg
        d = _unit(thigh)
        sagittal = np.degrees(np.arctan2(np.sum(d * fwd, -1), -np.sum(d * up, -1)))
        ok &= (sagittal <= 125.0) & (sagittal >= -35.0)
        ok &= np.degrees(np.arcsin(np.clip(side * np.sum(d * left, -1), -1, 1))) <= 60.0
        sho, elb, wri = p[:, L[f"{s}_shoulder"]], p[:, L[f"{s}_elbow"]], p[:, L[f"{s}_wrist"]]
        ok &= _angle(elb - sho, wri - elb) <= 155.0
    ok &= _angle(p[:, L["head_top"]] - p[:, L["head_base"]], p[:, L["neck"]] - p[:, L["pelvis"]]) <= 75.0
    return ok


# --- augmentations --------------------------------------------------------------------------------
#: (joint moved, pivot, sigma in degrees, hinge?)
_PERTURB = (("l_knee", "l_hip", 12.0, False), ("r_knee", "r_hip", 12.0, False),
            ("l_ankle", "l_knee", 10.0, True), ("r_ankle", "r_knee", 10.0, True),
            ("neck", "pelvis", 8.0, False), ("head_base", "neck", 10.0, False),
            ("l_elbow", "l_shoulder", 20.0, False), ("r_elbow", "r_shoulder", 20.0, False),
            ("l_wrist", "l_elbow", 15.0, True), ("r_wrist", "r_elbow", 15.0, True))


def perturb_angles(p: np.ndarray, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """Random rotations at the joints of :data:`_PERTURB`; hinges turn about their own axis.
    Each is kept per pose only where :func:`within_limits` still holds."""
    B = p.shape[0]
    for joint, pivot, sigma, hinge in _PERTURB:
        j, k = L[joint], L[pivot]
        if hinge:
            parent = PARENTS[k]
            axis = np.cross(p[:, k] - p[:, parent], p[:, j] - p[:, k])
            fallback = _body_frame(p)[0]
            small = np.linalg.norm(axis, axis=-1, keepdims=True) < 1e-3 * np.linalg.norm(p[:, k] - p[:, parent], axis=-1, keepdims=True) ** 2
            axis = np.where(small, fallback, axis)
        else:
            axis = rng.normal(size=(B, 3))
        R = _axis_angle(axis, np.radians(rng.normal(0.0, sigma * scale, B)))
        q = _rotate_about(p, subtree(j), p[:, k], R)
        keep = within_limits(q)
        p = np.where(keep[:, None, None], q, p)
    return p


def scale_body(p: np.ndarray, rng: np.random.Generator, overall: tuple[float, float] = (0.85, 1.15),
               limbs: float = 0.05) -> np.ndarray:
    """Scales every bone by an overall factor and each limb chain by its own ``1 +- limbs``."""
    B = p.shape[0]
    s = rng.uniform(*overall, size=(B, 1))
    factors = np.repeat(s, len(LANDMARKS), axis=1)
    for chain in (("l_knee", "l_ankle", "l_toe"), ("r_knee", "r_ankle", "r_toe"), ("l_elbow", "l_wrist"),
                  ("r_elbow", "r_wrist")):
        f = 1.0 + rng.uniform(-limbs, limbs, size=B)
        for name in chain:
            factors[:, L[name]] *= f
    out = p.copy()
    for j in range(1, len(LANDMARKS)):  # parents come first in LANDMARKS
        par = PARENTS[j]
        out[:, j] = out[:, par] + factors[:, j, None] * (p[:, j] - p[:, par])
    return canonicalise(out)


def mirror(p: np.ndarray) -> np.ndarray:
    """x -> -x with left and right labels swapped."""
    out = p[:, list(FLIP)].copy()
    out[..., 0] *= -1
    return out


def bend(p: np.ndarray, rng: np.random.Generator, degrees: tuple[float, float] = (20.0, 90.0)) -> np.ndarray:
    """Flexes the trunk forward about the hip line through the pelvis."""
    left, _, _ = _body_frame(p)
    R = _axis_angle(left, np.radians(rng.uniform(*degrees, p.shape[0])))
    q = _rotate_about(p, subtree(L["neck"]), p[:, L["pelvis"]], R)
    return canonicalise(q)


def reach(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One arm (random side) points to a random direction in the front/upper hemisphere with the
    elbow mostly extended (0-40 deg flexion)."""
    B = p.shape[0]
    left, up, fwd = _body_frame(p)
    side = rng.random(B) < 0.5
    out = p.copy()
    for s, mask in (("l", side), ("r", ~side)):
        if not np.any(mask):
            continue
        q = p[mask]
        lm, um, fm = left[mask], up[mask], fwd[mask]
        count = int(np.count_nonzero(mask))
        az = rng.uniform(-0.6, 0.6, count) * np.pi / 2 + (0.35 if s == "l" else -0.35)
        el = np.radians(rng.uniform(-20.0, 80.0, count))
        target = (np.cos(el)[:, None] * (np.cos(az)[:, None] * fm + np.sin(az)[:, None] * lm)
                  + np.sin(el)[:, None] * um)
        sho, elb = L[f"{s}_shoulder"], L[f"{s}_elbow"]
        cur = q[:, elb] - q[:, sho]
        axis = np.cross(cur, target)
        R = _axis_angle(axis, np.radians(_angle(cur, target)))
        q = _rotate_about(q, subtree(elb), q[:, sho], R)
        # straighten the elbow towards 0-40 deg flexion
        wri = L[f"{s}_wrist"]
        upper, fore = q[:, elb] - q[:, sho], q[:, wri] - q[:, elb]
        flex = _angle(upper, fore)
        goal = rng.uniform(0.0, 40.0, count)
        axis = np.cross(upper, fore)
        axis = np.where(np.linalg.norm(axis, axis=-1, keepdims=True) < 1e-6, lm, axis)
        R = _axis_angle(axis, np.radians(goal - flex))
        q = _rotate_about(q, [wri], q[:, elb], R)
        out[mask] = q
    return canonicalise(out)


def crouch(p: np.ndarray, rng: np.random.Generator, depth: tuple[float, float] = (0.1, 0.45)) -> np.ndarray:
    """Lowers the pelvis by ``depth`` x leg length with the ankles fixed, solving each knee by
    two-bone IK in the leg's plane (knee forward), and leans the trunk forward to balance."""
    B = p.shape[0]
    left, up, fwd = _body_frame(p)
    out = p.copy()
    legs = np.linalg.norm(p[:, L["l_knee"]] - p[:, L["l_hip"]], axis=-1) + np.linalg.norm(
        p[:, L["l_ankle"]] - p[:, L["l_knee"]], axis=-1)
    drop = rng.uniform(*depth, B) * legs
    upper = [j for j in range(len(LANDMARKS)) if j not in subtree(L["l_knee"]) + subtree(L["r_knee"])]
    out[:, upper] -= drop[:, None, None] * np.array([0, 0, 1.0])
    out = _rotate_about(out, subtree(L["neck"]), out[:, L["pelvis"]],
                        _axis_angle(left, np.radians(rng.uniform(0.3, 0.8, B) * np.degrees(np.arcsin(np.clip(drop / legs, 0, 1))))))
    for s in ("l", "r"):
        hip, knee, ankle = L[f"{s}_hip"], L[f"{s}_knee"], L[f"{s}_ankle"]
        a = np.linalg.norm(p[:, knee] - p[:, hip], axis=-1)
        b = np.linalg.norm(p[:, ankle] - p[:, knee], axis=-1)
        H, A = out[:, hip], out[:, ankle]
        d = np.clip(np.linalg.norm(A - H, axis=-1), np.abs(a - b) + 1e-3, a + b - 1e-3)
        e = _unit(A - H)
        x = (a * a - b * b + d * d) / (2 * d)
        h = np.sqrt(np.maximum(a * a - x * x, 0.0))
        bend_dir = _unit(fwd - np.sum(fwd * e, -1, keepdims=True) * e)
        new_knee = H + x[:, None] * e + h[:, None] * bend_dir
        shift = new_knee - out[:, knee]
        out[:, knee] = new_knee
        # the ankle subtree stays; the ankle now sits at distance d along e from the hip
        new_ankle = H + d[:, None] * e
        moved = new_ankle - out[:, ankle]
        for j in subtree(ankle):
            out[:, j] += moved
        del shift
    return canonicalise(out)


@dataclass
class PosePrior:
    """Canonical mocap landmarks ``(N, 23, 3)`` and a seeded sampler with augmentation.
    ``variant_probability`` is the share of samples given one of bend / reach / crouch."""

    landmarks: np.ndarray
    augment: bool = True
    variant_probability: float = 0.4
    mirror_probability: float = 0.5
    angle_scale: float = 1.0

    @classmethod
    def from_folder(cls, folder: str | Path, holdout: Sequence[str] = (), stride: int = 4, **kw) -> "PosePrior":
        trials = load_cmu_poses(folder, stride, exclude=holdout)
        log.info("pose prior: %d trials, %d poses", len(trials), sum(len(v) for v in trials.values()))
        return cls(np.concatenate(list(trials.values())), **kw)

    def __len__(self) -> int:
        return int(self.landmarks.shape[0])

    def sample_landmarks(self, rng: np.random.Generator, n: int) -> np.ndarray:
        picks = rng.integers(0, len(self), n)
        p = self.landmarks[picks]
        if not self.augment:
            return p.copy()
        p = perturb_angles(p, rng, self.angle_scale)
        u = rng.random(n)
        third = self.variant_probability / 3
        for k, fn in enumerate((bend, reach, crouch)):
            m = (u >= k * third) & (u < (k + 1) * third)
            if m.any():
                q = fn(p[m], rng)
                keep = within_limits(q)  # a variant that breaks a limit is dropped for that pose
                p[np.flatnonzero(m)[keep]] = q[keep]
        m = rng.random(n) < self.mirror_probability
        if m.any():
            p[m] = mirror(p[m])
        p = scale_body(p, rng)
        # nothing may pass through the floor (e.g. hands of a deep bend): fall back to the mocap pose
        below = p[..., 2].min(axis=-1) < -1e-6
        if below.any():
            p[below] = canonicalise(self.landmarks[picks[below]])
        return p

    def sample(self, rng: np.random.Generator, n: int, skeleton: str = "coco17") -> np.ndarray:
        """``(n, J, 3)`` poses in mm (z up, pelvis at the origin, feet on the floor)."""
        return landmarks_to_skeleton(self.sample_landmarks(rng, n), skeleton)

    def augmented_pool(self, n: int, seed: int = 0, skeleton: str = "coco17", chunk: int = 4096) -> np.ndarray:
        """``(n, J, 3)`` augmented poses drawn once in large batches (fast: the augmentation is
        vectorised). Wrap in :class:`fastervoxelpose.datasets.synthetic.PosePool` for a scene generator
        that stays reproducible and draws poses by index (20,000 COCO poses take 8 MB)."""
        rng = np.random.default_rng(seed)
        return np.concatenate([self.sample(rng, min(chunk, n - i), skeleton) for i in range(0, n, chunk)])
