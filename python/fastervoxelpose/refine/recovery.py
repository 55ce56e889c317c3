"""Proposals recovered from the 2D people that no proposal explains (keypoint evidence).

The bird's-eye detector gives two people who stand half a metre apart one peak, in the
worst case between them (docs/MODEL_ZOO.md: of the 11 people the shipped model missed on 100
clean Shelf validation scenes, 9 stood 0.49-0.78 m from another person). Their 2D people are still
there, in every view that sees them. A proposal *explains* a 2D person when its root projects
onto the 2D person's root (the mean of its root joints) within ``explain_mm`` at the root's depth.

Each pair of 2D people of two views, one of them explained by no proposal and not both by the
same one, whose roots meet (within twice the agreement below), is triangulated joint by joint
(two views: the reprojection residual is the epipolar disagreement). A pair that shares at least
``min_joints`` joints, whose shared joints agree (median residual within ``agree_fraction`` of the
person's size in the smaller view, but at least ``agree_min_px``) and lie within
:data:`MAX_REACH_MM` of their root, is one person; its triangulated root, unless a proposal's root
is within :data:`SAME_PERSON_MM` of it, is a proposal for the joint network. Two people at random
agree on few joints along the epipolar lines, and the median over six or more of them does not
pass by chance; a person's own detector swap of left and right moves a few joints only.

But two people who stand on the same epipolar lines (cameras at one height, people of one height
at one depth) agree as one person does: a ghost between them. So every other view whose image
holds the recovered root must show a 2D person on the triangulated joints (within
:data:`THIRD_VIEW_COST`): the people recovered are those that two views see and the others
cannot, or that three views or more show.

The proposals are made before the joint network (:meth:`fastervoxelpose.refine.FrameGate.recover`,
called by the models through :func:`fastervoxelpose.core.proposal_gates.recovered_proposals`), so
the recovered person gets the network's whole pose, and the verification and refinement treat it
as any other.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .association import KeypointEvidence, keypoint_costs, pose_pixels, pose_sizes
from .gate import people_roots, roots_near, views_imaging
from .triangulation import RigArrays, project_pixels, triangulate

__all__ = ["MAX_REACH_MM", "SAME_PERSON_MM", "THIRD_VIEW_COST", "explained_people", "recovered_roots"]

#: The farthest a person's joint is from their root (a hand raised over the head is about 1.1 m
#: from the mid-hip): a triangulated pair of 2D people with a joint farther than this is two people.
MAX_REACH_MM = 1500.0

#: A recovered root closer than this (mm) to a proposal's root, or to a recovered root before it,
#: is that person's (a proposal's root error on a found person is well inside it; of the people
#: the shipped model missed on clean Shelf validation scenes, the nearest proposal was 277 mm away).
SAME_PERSON_MM = 250.0

#: A third view shows a recovered person when one of its 2D people is within this association
#: cost (median joint distance over the person's size in the view) of the triangulated joints:
#: three times the agreement of a refined joint (``RefineConfig.agree_fraction``), for the
#: detector's noise on a pose that two views triangulated.
THIRD_VIEW_COST = 0.09


def explained_people(cams: RigArrays, roots: np.ndarray, people: np.ndarray, explain_mm: float) -> np.ndarray:
    """``(K, V, P)`` bool: the 2D people (their roots ``(V, P, 2)``, NaN: none) on whose root each
    of ``roots`` ``(K, 3)`` projects, within ``explain_mm`` at its depth."""
    if not len(roots):
        return np.zeros((0, *people.shape[:2]), bool)
    return roots_near(cams, roots, people, explain_mm)[0]


def _pairs(explained: np.ndarray, has_root: np.ndarray, seen: np.ndarray, min_joints: int) -> np.ndarray:
    """``(N, 4)`` the pairs ``(a, p, b, q)`` of 2D people (view a's p, view b's q, a < b) worth
    triangulating: both with a root, sharing ``min_joints`` joints, at least one of them explained
    by no proposal, and not both by the same one (that proposal's person)."""
    V = has_root.shape[0]
    free = has_root & ~explained.any(axis=0)                                         # (V, P)
    out = []
    for a in range(V):
        for b in range(a + 1, V):
            grid = np.meshgrid(np.flatnonzero(has_root[a]), np.flatnonzero(has_root[b]), indexing="ij")
            p, q = grid[0].ravel(), grid[1].ravel()
            ok = (free[a, p] | free[b, q]) & ~(explained[:, a, p] & explained[:, b, q]).any(axis=0) \
                & ((seen[a, p] & seen[b, q]).sum(axis=-1) >= min_joints)
            out.append(np.stack([np.full(ok.sum(), a), p[ok], np.full(ok.sum(), b), q[ok]], axis=1))
    return np.concatenate(out).astype(np.int64) if out else np.zeros((0, 4), np.int64)


def recovered_roots(cams: RigArrays, roots: np.ndarray, evidence: KeypointEvidence, root_joints: Sequence[int],
                    image_sizes: Sequence[tuple[int, int] | None], flip: np.ndarray, explain_mm: float = 100.0,
                    min_joints: int = 6, agree_fraction: float = 0.03, agree_min_px: float = 4.0) -> np.ndarray:
    """The roots ``(M, 3)`` (world mm, best first) of the people that the 2D people no proposal
    explains show to two views or more (see the module docstring).

    Args:
        cams: the rig.
        roots: ``(K, 3)`` the proposals' roots (those the joint network will run on).
        evidence: the frame's 2D people, in the model's joints.
        root_joints: the joints whose mean is the root (the model config's).
        image_sizes: the views' ``(W, H)`` (None: unknown).
        flip: the skeleton's left/right pairs (:func:`~fastervoxelpose.refine.association.flip_pairs`).
        explain_mm: a proposal's root within this of a 2D person's root (mm at its depth)
            explains that 2D person.
        min_joints: joints a pair of 2D people must share.
        agree_fraction, agree_min_px: the median reprojection residual up to which the pair
            agrees, as a fraction of the person's size in the view (and at least these pixels).
    """
    roots = np.asarray(roots, dtype=np.float64).reshape(-1, 3)
    people = people_roots(evidence, root_joints)                                     # (V, P, 2)
    V, P, J = evidence.pixels.shape[:3]
    explained = explained_people(cams, roots, people, explain_mm)                    # (K, V, P)
    has_root = np.isfinite(people).all(axis=-1)
    if not (has_root & ~explained.any(axis=0)).any():  # every 2D person explained: the usual frame
        return np.zeros((0, 3))
    seen = (evidence.scores > 0) & np.isfinite(evidence.pixels).all(axis=-1)            # (V, P, J)
    sizes = pose_sizes(evidence.pixels, seen)                                         # (V, P)
    pairs = _pairs(explained, has_root, seen, min_joints)
    if not len(pairs):
        return np.zeros((0, 3))
    a, p, b, q = pairs.T
    rows = np.arange(len(pairs))
    limit = np.maximum(agree_fraction * np.minimum(sizes[a, p], sizes[b, q]), agree_min_px)    # (N,)
    # the roots first: most pairs are two people, whose roots the epipolar lines already part
    pixels = np.full((len(pairs), V, 2), np.nan)
    pixels[rows, a], pixels[rows, b] = people[a, p], people[b, q]
    tri = triangulate(cams, pixels, np.isfinite(pixels[..., 0]).astype(np.float64), np.inf, steps=1)
    meet = np.fmax(tri.residual_px[rows, a], tri.residual_px[rows, b]) <= 2.0 * limit
    pairs, limit = pairs[meet], limit[meet]
    if not len(pairs):
        return np.zeros((0, 3))
    n = len(pairs)
    a, p, b, q = pairs.T
    rows = np.arange(n)
    both = seen[a, p] & seen[b, q]                                                   # (n, J)
    pixels = np.full((n, J, V, 2), np.nan)
    weights = np.zeros((n, J, V))
    pixels[rows, :, a] = np.where(both[..., None], evidence.pixels[a, p], np.nan)
    pixels[rows, :, b] = np.where(both[..., None], evidence.pixels[b, q], np.nan)
    weights[rows, :, a] = np.where(both, evidence.scores[a, p], 0.0)
    weights[rows, :, b] = np.where(both, evidence.scores[b, q], 0.0)
    # no agreement gate in the triangulation itself: two views have no outlier to drop
    tri = triangulate(cams, pixels.reshape(n * J, V, 2), weights.reshape(n * J, V), np.inf, steps=2)
    points = tri.points.reshape(n, J, 3)
    residual = np.nanmax(np.where(weights.reshape(n * J, V) > 0, tri.residual_px, np.nan).reshape(n, J, V),
                         axis=-1, initial=-np.inf)
    candidates: list[tuple[float, int, np.ndarray]] = []
    for i in range(n):
        placed = np.isfinite(points[i]).all(axis=-1) & np.isfinite(residual[i])
        if placed.sum() < min_joints or not placed[list(root_joints)].all():
            continue
        median = float(np.median(residual[i, placed]))
        agree = placed & (residual[i] <= limit[i])
        root = points[i, list(root_joints)].mean(axis=0)
        if median > limit[i] or not agree[list(root_joints)].all() \
                or np.linalg.norm(points[i, agree] - root, axis=-1).max() > MAX_REACH_MM \
                or (len(roots) and np.linalg.norm(roots - root, axis=1).min() < SAME_PERSON_MM):
            continue
        candidates.append((median / limit[i] - int(agree.sum()), i, root))
    if candidates:
        # two people on one pair of epipolar lines agree as well as one person does (a ghost
        # between them): every other view whose image holds the root must show the person
        which = np.array([i for _, i, _ in candidates])
        at = points[which]                                                               # (C, J, 3)
        proj, front = pose_pixels(cams, np.nan_to_num(at))[:2]
        front &= np.isfinite(at).all(axis=-1)[:, None, :]
        costs = keypoint_costs(proj, front, evidence, flip, min_joints)                 # (C, V, P)
        shown = np.asarray((costs <= THIRD_VIEW_COST).any(axis=-1))
        imaged = views_imaging(cams, np.array([c[2] for c in candidates]), image_sizes)
        each = np.arange(len(candidates))
        shown[each, pairs[which, 0]] = shown[each, pairs[which, 2]] = True  # the pair's own views
        candidates = [c for c, ok in zip(candidates, (shown | ~imaged).all(axis=1)) if ok]
    used: set[tuple[int, int]] = set()
    out: list[np.ndarray] = []
    for _, i, root in sorted(candidates, key=lambda c: (c[0], c[1])):
        a, p, b, q = pairs[i]
        if (a, p) in used or (b, q) in used or any(np.linalg.norm(root - r) < SAME_PERSON_MM for r in out):
            continue
        used.update({(a, p), (b, q)})
        out.append(root)
    return np.array(out).reshape(-1, 3)
