"""The proposal gate: which of the detector's proposals two views can see, decided before the
joint network runs.

A person stands where their 2D root (the mid-hip) is in every view that sees them. A proposal
whose root lies, within ``gate_mm`` at its depth, on no 2D person's root in at least
``min_views`` views is a ghost of the bird's-eye map: the verification (:mod:`.verification`)
needs ``min_views`` views agreeing with a pose, and no view can agree with a person who is not
there. A view whose image does not hold the root is not asked to show it (``image_sizes`` of
:func:`gate_proposals`). Gating the proposals first spares the joint network (the costliest
stage, per person) the ghosts of an undertrained detector: on the Pose2Sim trial it ran on 146
proposals in 30 frames, of which the verification kept 60, and all 60 and 6 ghosts passed the
gate.

Keypoint evidence: a view supports a proposal when some 2D person's root (the mean of the root
joints it has) is within ``gate_mm`` of the projected root, measured at the root's depth (pixels
x depth / focal length); a 2D person without root joints supports it when the projected root is
inside its keypoints' box grown by ``gate_mm``. Heatmap evidence: when a root joint's heatmap has
a peak of at least ``min_peak`` within ``gate_mm`` of the projected root, or a shoulder's or a
knee's heatmap has one that close to where that joint of a person standing on the root would be
(:data:`TORSO_HEIGHTS_MM`, given by ``torso`` of :func:`gate_proposals`): heatmaps have no
"2D person" whose box could stand in for hips that the noise or an occluder took from one view.
"""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from ..core.proposal_gates import ProposalGate
from ..core.skeletons import SKELETONS, get_skeleton
from .association import HeatmapEvidence, KeypointEvidence, heatmap_observations
from .triangulation import RigArrays, project_pixels

__all__ = ["ProposalGate", "TORSO_HEIGHTS_MM", "torso_joints", "people_roots", "roots_near", "root_support",
           "views_imaging", "gate_proposals"]


def people_roots(evidence: KeypointEvidence, root_joints: Sequence[int]) -> np.ndarray:
    """``(V, P, 2)`` each 2D person's root: the mean of the root joints it has (NaN: none)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)  # all-NaN rows: no root
        return np.nanmean(evidence.pixels[:, :, list(root_joints)], axis=2)


def roots_near(cams: RigArrays, roots: np.ndarray, people: np.ndarray,
               mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Which 2D roots ``people`` ``(V, P, 2)`` (:func:`people_roots`) each root ``(K, 3)``
    projects onto within ``mm`` at its depth: ``near`` ``(K, V, P)`` (in front of the camera
    only), and the roots' ``pixels`` ``(K, V, 2)``, ``front`` ``(K, V)`` and that radius in
    pixels ``(K, V)``."""
    pixels, depth = project_pixels(cams, roots)                                  # (K, V, 2), (K, V)
    front = depth > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        radius_px = mm * cams.focal.mean(axis=1)[None, :] / np.where(front, depth, np.inf)   # (K, V)
        near = np.linalg.norm(pixels[:, :, None, :] - people[None], axis=-1) <= radius_px[..., None]
    return near & front[..., None], pixels, front, radius_px


def _keypoint_support(cams: RigArrays, roots: np.ndarray, evidence: KeypointEvidence,
                      root_joints: Sequence[int], gate_mm: float) -> np.ndarray:
    people = people_roots(evidence, root_joints)
    near, pixels, front, gate_px = roots_near(cams, roots, people, gate_mm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)  # all-NaN rows: no box
        lo = np.nanmin(evidence.pixels, axis=2)                                       # (V, P, 2)
        hi = np.nanmax(evidence.pixels, axis=2)
    no_root = ~np.isfinite(people).all(axis=-1)                                       # (V, P)
    grow = gate_px[..., None, None]
    inside = ((pixels[:, :, None, :] >= lo[None] - grow) & (pixels[:, :, None, :] <= hi[None] + grow)).all(axis=-1)
    return front & (near | (no_root[None] & inside)).any(axis=-1)


#: The heatmap gate's window is at most this many heatmap pixels (a root beside a camera would
#: otherwise ask for a window the size of the image).
MAX_GATE_WINDOW = 32

#: Where a standing adult's shoulders and knees are, mm above (below) the mid-hip root, world z
#: up (shoulders about 1.45 m and hips 0.95 m above the floor, knees 0.5 m): a heatmap gate that
#: finds no hip peak near a proposal's root in a view looks for these joints' peaks there, within
#: the same ``gate_mm`` (which also covers a stoop or a bent knee).
TORSO_HEIGHTS_MM = {"l_shoulder": 500.0, "r_shoulder": 500.0, "l_knee": -450.0, "r_knee": -450.0}


def torso_joints(skeleton: str) -> tuple[tuple[int, float], ...]:
    """``((joint index, height above the root, mm), ...)`` of the :data:`TORSO_HEIGHTS_MM` joints
    that ``skeleton`` has (the heatmap gate's ``torso``); none for a skeleton that is not one of
    :data:`fastervoxelpose.core.skeletons.SKELETONS` (its joints have no known names)."""
    if skeleton not in SKELETONS:
        return ()
    names = get_skeleton(skeleton).joints
    return tuple((names.index(name), height) for name, height in TORSO_HEIGHTS_MM.items() if name in names)


def _heatmap_support(cams: RigArrays, roots: np.ndarray, evidence: HeatmapEvidence,
                     root_joints: Sequence[int], gate_mm: float, min_peak: float,
                     torso: Sequence[tuple[int, float]] = ()) -> np.ndarray:
    # each searched joint with the height above the root where it is looked for
    searched = [(int(j), 0.0) for j in root_joints] + [(int(j), float(h)) for j, h in torso]
    joints = [j for j, _ in searched]
    own = HeatmapEvidence(np.ascontiguousarray(np.asarray(evidence.heatmaps)[..., joints]), evidence.geometry,
                          evidence.peak_offset)
    K, R, V = len(roots), len(joints), cams.num_views
    points = roots[:, None, :] + np.array([[0.0, 0.0, h] for _, h in searched])[None]   # (K, R, 3)
    pixels, depth = project_pixels(cams, points.reshape(K * R, 3))              # (K * R, V, 2), (K * R, V)
    proj = pixels.reshape(K, R, V, 2).transpose(0, 2, 1, 3)                       # (K, V, R, 2)
    depth = depth.reshape(K, R, V).transpose(0, 2, 1)
    front = depth > 0
    scale = np.array([abs(float(g.image_to_heatmap[0, 0])) for g in own.geometries()])
    with np.errstate(invalid="ignore", divide="ignore"):
        reach = cams.focal[:, 0][None, :, None] * scale[None, :, None] * gate_mm / np.where(front, depth, np.inf)
    window = int(np.clip(np.ceil(np.nanmax(reach, initial=2.0)), 2, MAX_GATE_WINDOW))
    obs = heatmap_observations(proj, front, depth, cams, own, min_peak, gate_mm, window)
    return (obs.weights > 0).any(axis=-1)


def root_support(cams: RigArrays, roots: np.ndarray, evidence: KeypointEvidence | HeatmapEvidence,
                 root_joints: Sequence[int], gate_mm: float, min_peak: float = 0.15,
                 torso: Sequence[tuple[int, float]] = ()) -> np.ndarray:
    """Which views see each proposal's root (see the module docstring).

    Args:
        cams: the rig.
        roots: ``(K, 3)`` proposal roots, world mm.
        evidence: the frame's 2D evidence, in the model's joints.
        root_joints: the joints whose mean is the root (the model config's ``root_joints``).
        gate_mm: how far from a 2D root a proposal may be, mm at its depth.
        min_peak: heatmap evidence: the smallest peak that counts.
        torso: heatmap evidence: ``(joint, mm above the root)`` pairs whose peaks also show the
            proposal (:func:`torso_joints`); keypoint evidence has the person's box instead.

    Returns:
        ``(K, V)`` bool.

    Raises:
        ValueError: ``roots`` is not ``(K, 3)``, or a root joint is not in the evidence.
    """
    roots = np.asarray(roots, dtype=np.float64)
    if roots.ndim != 2 or roots.shape[1] != 3:
        raise ValueError(f"roots: expected (K, 3) world mm, got shape {roots.shape}")
    joints = evidence.pixels.shape[2] if isinstance(evidence, KeypointEvidence) else evidence.heatmaps.shape[-1]
    if not root_joints or any(not 0 <= j < joints for j in root_joints):
        raise ValueError(f"root_joints: expected indices in [0, {joints}), got {tuple(root_joints)}")
    if any(not 0 <= j < joints for j, _ in torso):
        raise ValueError(f"torso: expected joint indices in [0, {joints}), got {tuple(j for j, _ in torso)}")
    if len(roots) == 0:
        return np.zeros((0, cams.num_views), bool)
    if isinstance(evidence, KeypointEvidence):
        return _keypoint_support(cams, roots, evidence, root_joints, gate_mm)
    return _heatmap_support(cams, roots, evidence, root_joints, gate_mm, min_peak, torso)


def views_imaging(cams: RigArrays, points: np.ndarray, image_sizes: Sequence[tuple[int, int] | None]) -> np.ndarray:
    """``(K, V)`` bool: which views' images hold each point ``(K, 3)`` (in front of the camera,
    its projection inside ``[0, W-1] x [0, H-1]``; a view of unknown size, None, only in front)."""
    pixels, depth = project_pixels(cams, np.asarray(points, dtype=np.float64))   # (K, V, 2), (K, V)
    known = np.array([wh is not None for wh in image_sizes])
    size = np.array([(1, 1) if wh is None else wh for wh in image_sizes], dtype=np.float64)  # (V, 2)
    with np.errstate(invalid="ignore"):
        inside = np.all((pixels >= 0) & (pixels <= size[None] - 1), axis=-1)
    return (depth > 0) & (inside | ~known[None])


def gate_proposals(cams: RigArrays, roots: np.ndarray, evidence: KeypointEvidence | HeatmapEvidence,
                   root_joints: Sequence[int], gate_mm: float, min_views: int, min_peak: float = 0.15,
                   image_sizes: Sequence[tuple[int, int] | None] | None = None,
                   torso: Sequence[tuple[int, float]] = ()) -> np.ndarray:
    """``(K,)`` bool: the proposals whose root at least ``min_views`` views see
    (:func:`root_support`, with ``torso``).

    With ``image_sizes`` (the views' ``(W, H)``), a view whose image does not hold the projected
    root cannot show it and is not asked to: a proposal needs ``min_views`` supporting views, or
    as many as image its root, but at least one. A person whose hips only one view images while
    another shows the upper body passes, and the verification decides (it needs ``min_views``
    views of ``min_joints`` joints, any joints); without the rule the gate dropped such people
    before the joint network ran (docs/MODEL_ZOO.md, "The proposal gate and the views that image
    the root")."""
    support = root_support(cams, roots, evidence, root_joints, gate_mm, min_peak, torso).sum(axis=1)
    if image_sizes is None or not len(support):
        return support >= min_views
    if len(image_sizes) != cams.num_views:
        raise ValueError(f"image_sizes: expected one (W, H) per view ({cams.num_views}), got {len(image_sizes)}")
    need = np.clip(views_imaging(cams, roots, image_sizes).sum(axis=1), 1, min_views)
    return support >= need

