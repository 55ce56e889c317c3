"""Multi-view verification and refinement of the network's poses (after the joint network).

The networks know *who is where*; the 2D evidence of each view knows *where each joint is* far
more precisely than a voxel. :func:`refine_poses` takes a frame's candidate poses (the model's
valid detections) and that frame's 2D evidence, and

0. **gates** the detector's proposals (:mod:`.gate`, before the joint network where the caller
   gives the model :meth:`Refiner.proposal_gate`): a proposal whose root no two views see is a
   ghost, and the joint network never runs on it; with keypoint evidence it also *recovers*
   proposals from the 2D people that no proposal explains, two views' worth triangulated
   (:mod:`.recovery`): the people the detector's bird's-eye map merged with a neighbour;
1. **associates** every pose with every view: the 2D person that matches its reprojection best
   (keypoints, :class:`KeypointEvidence`) or, per joint, the sub-pixel heatmap peak near the
   projected joint (heatmaps, :class:`HeatmapEvidence`); see :mod:`.association`;
2. **verifies** them (:mod:`.verification`): a pose that fewer than two views support, or whose
   support another pose already explains, is a ghost and is dropped; duplicates are merged (3D
   non-maximum suppression on whole poses);
3. **refines** each joint (:mod:`.triangulation`): re-triangulated from its supporting views
   (confidence-weighted DLT, Gauss-Newton on the reprojection error, robust to one outlier view),
   then weighed against the network's joint as a prior, by the views' measured noise
   (:mod:`.prior`); a joint that only one view observes is moved onto that view's ray
   (:mod:`.single_view`), and one that no view observes keeps the network's position.

Modes (``refine=`` everywhere a model runs, ``--refine`` on the command line): ``"full"`` (the
default: 1-3), ``"verify"`` (1-2, the network's joints) and ``"none"`` (the network alone).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..core.cameras import CameraRig
from ..core.geometry import HeatmapGeometry
from .association import (HeatmapEvidence, KeypointEvidence, Observations, flip_pairs, heatmap_observations,
                          keypoint_costs, keypoint_observations, near_images, pose_pixels, pose_sizes)
from .single_view import onto_rays
from .gate import ProposalGate, gate_proposals, torso_joints
from .prior import view_noise_px, with_prior
from .recovery import recovered_roots
from .triangulation import RigArrays, Triangulation, project_pixels, triangulate
from .verification import Selection, select_poses

__all__ = ["REFINE_MODES", "ProposalGate", "FrameGate", "RefineConfig", "RefinedPoses", "KeypointEvidence", "HeatmapEvidence", "Refiner",
           "refine_poses", "frame_evidence", "check_mode"]

#: The refinement modes, from the most to the least work.
REFINE_MODES = ("full", "verify", "none")


def check_mode(mode: str, name: str = "refine") -> str:
    """``mode`` if it is one of :data:`REFINE_MODES`, else a ValueError naming ``name``."""
    if mode not in REFINE_MODES:
        raise ValueError(f"{name}: expected one of {list(REFINE_MODES)}, got {mode!r}")
    return mode


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :func:`refine_poses` (the defaults are the shipped behaviour).

    Attributes:
        min_views: views that must support a pose (and agree on a joint to re-triangulate it).
        min_joints: joints a view must share with a pose to support it.
        association_gate: the largest association cost (median joint distance / the pose's size
            in the view) of a 2D person.
        agree_fraction: the reprojection residual up to which a view agrees with a joint, as a
            fraction of the pose's size in the view ...
        agree_min_px: ... but never below this many pixels (nor below 2 heatmap pixels).
        nms_mm: poses closer than this (mean joint distance) are duplicates.
        min_peak: the smallest heatmap peak that counts as evidence.
        window_mm: the heatmap search window's half-width, mm at the joint's depth ...
        max_window: ... at most this many heatmap pixels (and at least 2).
        wide_factor: a pose with fewer than ``min_views`` views of ``min_joints`` peaks in its
            windows (the network placed it badly) looks again in windows this many times wider.
        keypoint_min_score: 2D joints at or below this score are missing.
        gauss_newton_steps: refinement steps after the DLT.
        single_view_rays: a joint that no two views agree on but one view observes is moved
            onto that view's ray (the closest point to the network's joint, moved by the pose's
            mean error on its triangulated joints) instead of keeping the network's joint.
        prior_mm: the network's joint (moved the same way) is a Gaussian prior of this standard
            deviation per axis for every triangulated joint, weighed against the views' measured
            noise (:mod:`.prior`); 0 triangulates from the views alone.
        gate_mm: the proposal gate (:mod:`.gate`): how far, mm at its depth, a proposal's root
            may be from a 2D root in a view that supports it; 0 turns the gate off.
        recover: keypoint evidence: the gate also recovers proposals from the 2D people that no
            proposal explains (:mod:`.recovery`), for the people the detector missed.
        recover_explain_mm: a proposal's root within this of a 2D person's root (mm at its
            depth) explains that 2D person.
        recover_min_joints: joints two views' 2D people must share to make a proposal.
    """

    min_views: int = 2
    min_joints: int = 4
    association_gate: float = 0.25
    agree_fraction: float = 0.03
    agree_min_px: float = 4.0
    nms_mm: float = 150.0
    min_peak: float = 0.15
    window_mm: float = 150.0
    max_window: int = 10
    wide_factor: float = 2.5
    keypoint_min_score: float = 0.1
    gauss_newton_steps: int = 3
    single_view_rays: bool = True
    prior_mm: float = 50.0
    gate_mm: float = 300.0
    recover: bool = True
    recover_explain_mm: float = 100.0
    recover_min_joints: int = 6

    def __post_init__(self) -> None:
        for name in ("min_views", "min_joints", "max_window", "gauss_newton_steps", "recover_min_joints"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < (2 if name in ("min_views", "max_window") else 0):
                raise ValueError(f"{name}: expected an integer >= {2 if name in ('min_views', 'max_window') else 0}, "
                                 f"got {value!r}")
        for name in ("association_gate", "agree_fraction", "agree_min_px", "nms_mm", "window_mm", "wide_factor",
                     "recover_explain_mm"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a finite value > 0, got {value!r}")
        if not np.isfinite(self.prior_mm) or self.prior_mm < 0:
            raise ValueError(f"prior_mm: expected a finite value >= 0 (0: no prior), got {self.prior_mm!r}")
        if not np.isfinite(self.gate_mm) or self.gate_mm < 0:
            raise ValueError(f"gate_mm: expected a finite value >= 0 (0: no gate), got {self.gate_mm!r}")


@dataclass
class RefinedPoses:
    """The poses that leave :func:`refine_poses`, best first.

    Attributes:
        poses: ``(N, J, 3)`` world mm.
        scores: ``(N,)`` the network's scores.
        index: ``(N,)`` which input pose each is.
        views: ``(N, J)`` int, the views each joint was triangulated from (1: placed on one
            view's ray, 0: the network's joint).
        residual_px: ``(N, J)`` RMS reprojection error over those views, pixels (NaN for 0 views).
        support: ``(N,)`` the views that support each pose.
        ghosts, duplicates: input indices dropped as ghosts / duplicates (the ghosts include
            the proposals the gate dropped).
        refined: whether the joints were re-triangulated (mode ``"full"``).
    """

    poses: np.ndarray
    scores: np.ndarray
    index: np.ndarray
    views: np.ndarray
    residual_px: np.ndarray
    support: np.ndarray
    ghosts: list[int] = field(default_factory=list)
    duplicates: list[int] = field(default_factory=list)
    refined: bool = True

    def __len__(self) -> int:
        return len(self.index)


Evidence = KeypointEvidence | HeatmapEvidence


def _unrefined(poses: np.ndarray, scores: np.ndarray, index: np.ndarray, V: int) -> RefinedPoses:
    N, J = poses.shape[:2]
    return RefinedPoses(poses.copy(), scores.copy(), index, np.zeros((N, J), np.int64), np.full((N, J), np.nan),
                        np.zeros(N, np.int64), refined=False)


def _own_observations(candidates: Observations, kept: np.ndarray, selected: Observations) -> Observations:
    """Every observation of the accepted poses ``kept`` that no other accepted pose took: per
    view and joint the verified one (``selected``, one row per accepted pose) where there is one,
    else the candidate's own (``candidates[kept]``: a joint only one view sees, or a view that
    supports too few joints, is not in ``selected``)."""
    pixels, weights, keys = (np.array(getattr(candidates, f)[kept]) for f in ("pixels", "weights", "keys"))
    has = selected.weights > 0                                                      # (N, V, J)
    pixels = np.where(has[..., None], selected.pixels, pixels)
    weights = np.where(has, selected.weights, weights)
    keys = np.where(has, selected.keys, keys)
    owner = {int(key): i for i, row in enumerate(selected.keys) for key in np.unique(row[row >= 0])}
    mine = np.arange(len(kept))[:, None, None]
    taken = np.vectorize(lambda key: owner.get(int(key), -1), otypes=[np.int64])(keys) if keys.size else keys
    free = (keys >= 0) & ((taken < 0) | (taken == mine))
    return Observations(np.where(free[..., None], pixels, np.nan), np.where(free, weights, 0.0),
                        np.where(free, keys, -1))


def _shifted(network: np.ndarray, refined: np.ndarray, triangulated: np.ndarray, min_joints: int = 3) -> np.ndarray:
    """The network's poses ``(N, J, 3)`` moved by their mean error on the ``triangulated`` joints
    (the part of its error that is the whole person's offset); unmoved with fewer than
    ``min_joints`` triangulated joints."""
    count = triangulated.sum(axis=1)
    shift = np.where(triangulated[..., None], refined - network, 0.0).sum(axis=1) / np.maximum(count, 1)[:, None]
    return network + np.where((count >= min_joints)[:, None], shift, 0.0)[:, None, :]


@dataclass(frozen=True)
class FrameGate:
    """One frame's proposal gate (:meth:`Refiner.proposal_gate`), a
    :class:`~fastervoxelpose.core.proposal_gates.RecoveringGate`: called on the proposals' roots,
    which of them two views see (:mod:`.gate`; all of them without ``gating``); ``recover``, the
    roots of the people the 2D people show and those proposals miss (:mod:`.recovery`; keypoint
    evidence with ``RefineConfig.recover``, else none)."""

    refiner: "Refiner"
    evidence: Evidence
    gating: bool = True

    def _passes(self, roots: np.ndarray) -> np.ndarray:
        r, cfg = self.refiner, self.refiner.config
        assert r.root_joints is not None  # proposal_gate makes no FrameGate without them
        return gate_proposals(r.cams, roots, self.evidence, r.root_joints, cfg.gate_mm, cfg.min_views, cfg.min_peak,
                              image_sizes=r.rig.image_sizes, torso=r.torso)

    def __call__(self, roots: np.ndarray) -> np.ndarray:
        return self._passes(roots) if self.gating else np.ones(len(roots), dtype=bool)

    def recover(self, roots: np.ndarray) -> np.ndarray:
        r, cfg = self.refiner, self.refiner.config
        assert r.root_joints is not None  # proposal_gate makes no FrameGate without them
        if not cfg.recover or not isinstance(self.evidence, KeypointEvidence):
            return np.zeros((0, 3))
        roots = np.asarray(roots, dtype=np.float64).reshape(-1, 3)
        if not self.gating and len(roots):
            roots = roots[self._passes(roots)]
        return recovered_roots(r.cams, roots, self.evidence, r.root_joints, r.rig.image_sizes, r.pairs,
                               cfg.recover_explain_mm, cfg.recover_min_joints, cfg.agree_fraction, cfg.agree_min_px)


class Refiner:
    """:func:`refine_poses` for one rig, with its camera arrays prepared once (use it per frame).

    ``root_joints`` (the model config's: the joints whose mean is the detector's root) turn the
    proposal gate on (:mod:`.gate`, ``RefineConfig.gate_mm``)."""

    def __init__(self, rig: CameraRig, skeleton: str, config: RefineConfig | None = None,
                 root_joints: Sequence[int] | None = None):
        if not isinstance(rig, CameraRig):
            raise ValueError(f"rig: expected a CameraRig, got {type(rig).__name__}")
        self.rig = rig
        self.cams = RigArrays.from_rig(rig)
        self.skeleton = skeleton
        self.pairs = flip_pairs(skeleton)
        self.config = config or RefineConfig()
        self.root_joints = None if root_joints is None else tuple(int(j) for j in root_joints)
        self.torso = torso_joints(skeleton)

    def proposal_gate(self, evidence: Evidence | None, mode: str = "full", gating: bool = True) -> "FrameGate | None":
        """The frame's proposal gate for the model (``model(..., proposal_gates=[gate])``): the
        joint network then skips the proposals this refiner would drop as ghosts anyway, and runs
        on the proposals it recovers (:class:`FrameGate`). None where there is no gate (no
        evidence, no ``root_joints``, ``gate_mm`` 0, mode ``"none"``).

        ``gating=False`` keeps every proposal but recovers as the gate would (the evaluation's
        network-only stage is the detector's proposals, all of them)."""
        check_mode(mode)
        if evidence is None or self.root_joints is None or self.config.gate_mm == 0 or mode == "none":
            return None
        return FrameGate(self, evidence, gating)

    def __call__(self, poses: np.ndarray, scores: np.ndarray, evidence: Evidence | None,
                 mode: str = "full", roots: np.ndarray | None = None) -> RefinedPoses:
        """See :func:`refine_poses`; ``roots`` ``(K, 3)``, the proposals' roots, turn the
        proposal gate on (with ``root_joints``): a pose whose root fails it is a ghost."""
        check_mode(mode)
        poses = np.asarray(poses, dtype=np.float64)
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if poses.ndim != 3 or poses.shape[-1] != 3 or len(poses) != len(scores):
            raise ValueError(f"poses, scores: expected (K, J, 3) and (K,), got {poses.shape} and {scores.shape}")
        if evidence is not None and mode != "none" and evidence.num_views != len(self.rig):
            raise ValueError(f"evidence: expected {len(self.rig)} views (the rig's), got {evidence.num_views}")
        gate = self.proposal_gate(evidence, mode) if roots is not None and len(poses) else None
        if gate is not None:
            roots = np.asarray(roots, dtype=np.float64)
            if roots.shape != (len(poses), 3):
                raise ValueError(f"roots: expected ({len(poses)}, 3), one per pose, got {roots.shape}")
            passed = np.flatnonzero(gate(roots))
            if len(passed) < len(poses):
                out = self._refine(poses[passed], scores[passed], evidence, mode)
                out.index = passed[out.index]
                gated = sorted(set(range(len(poses))) - set(passed.tolist()))
                out.ghosts = sorted([int(passed[g]) for g in out.ghosts] + gated)
                out.duplicates = [int(passed[d]) for d in out.duplicates]
                return out
        return self._refine(poses, scores, evidence, mode)

    def _refine(self, poses: np.ndarray, scores: np.ndarray, evidence: Evidence | None, mode: str) -> RefinedPoses:
        V, cfg = len(self.rig), self.config
        K, J = poses.shape[:2]
        index = np.arange(K)
        if mode == "none" or evidence is None or K == 0:
            return _unrefined(poses, scores, index, V)
        if evidence.num_views != V:
            raise ValueError(f"evidence: expected {V} views (the rig's), got {evidence.num_views}")
        proj, front, depth = pose_pixels(self.cams, poses)
        front &= near_images(proj, self.rig.image_sizes)
        size = pose_sizes(proj, front)                                            # (K, V) pixels
        rematch = None
        if isinstance(evidence, KeypointEvidence):
            if evidence.pixels.shape[2] != J:
                raise ValueError(f"evidence: expected 2D people with {J} joints (the model's), got "
                                 f"{evidence.pixels.shape[2]}")
            costs = keypoint_costs(proj, front, evidence, self.pairs, cfg.min_joints)
            costs = np.where(costs <= cfg.association_gate, costs, np.inf)
            choice = np.where(np.isfinite(costs).any(axis=2), np.argmin(costs, axis=2), -1)
            obs = keypoint_observations(proj, front, evidence, choice, self.pairs)
            min_px = np.full(V, cfg.agree_min_px)
            P = evidence.pixels.shape[1]

            def rematch(k: int, lost_views: np.ndarray, taken: set[int]) -> Observations:
                c = costs[k].copy()                                                # (V, P)
                keys = np.arange(V)[:, None] * P + np.arange(P)[None]
                c[np.isin(keys, list(taken))] = np.inf
                pick = np.where(np.isfinite(c).any(axis=1) & lost_views, np.argmin(c, axis=1), -1)
                if (pick < 0).all():  # no other 2D person within the gate (a ghost's usual case)
                    return Observations(np.full((1, V, J, 2), np.nan), np.zeros((1, V, J)),
                                        np.full((1, V, J), -1, np.int64))
                return keypoint_observations(proj[k:k + 1], front[k:k + 1], evidence, pick[None], self.pairs)
        else:
            hm = np.asarray(evidence.heatmaps)
            if hm.ndim != 4 or hm.shape[-1] != J:
                raise ValueError(f"evidence: expected heatmaps (V, H, W, J={J}) channel-last, got {hm.shape}")
            obs = heatmap_observations(proj, front, depth, self.cams, evidence, cfg.min_peak, cfg.window_mm,
                                       cfg.max_window)
            # a pose the network placed badly finds too few of its joints' peaks: look again, wider
            weak = np.flatnonzero(((obs.weights > 0).sum(axis=2) >= cfg.min_joints).sum(axis=1) < cfg.min_views)
            if weak.size:
                wide = heatmap_observations(proj[weak], front[weak], depth[weak], self.cams, evidence, cfg.min_peak,
                                            cfg.wide_factor * cfg.window_mm, int(cfg.wide_factor * cfg.max_window))
                for field_name in ("pixels", "weights", "keys"):
                    getattr(obs, field_name)[weak] = getattr(wide, field_name)
            # two heatmap pixels, in image pixels: the resolution of a peak
            min_px = np.array([max(cfg.agree_min_px, 2.0 / abs(float(g.image_to_heatmap[0, 0])))
                               for g in evidence.geometries()])
        agree_px = np.maximum(cfg.agree_fraction * size, min_px)                  # (K, V)
        first = self._triangulate(obs, agree_px, steps=1)  # only which views agree: one step suffices
        agree = first.used.reshape(K, J, V).transpose(0, 2, 1)
        # best first: the agreeing evidence weighed by the network's score. A ghost of two people
        # (one's rays in one view, the other's in another) can gather as much agreeing evidence as
        # either; ranked by evidence alone it came first and took a view from each of them
        evidence_weight = (obs.weights * agree).sum(axis=(1, 2))
        order = np.lexsort((-scores, -evidence_weight, -evidence_weight * np.clip(scores, 0.0, None)))
        candidates = np.where(np.isfinite(first.points).reshape(K, J, 3), first.points.reshape(K, J, 3), poses)
        sel: Selection = select_poses(order, obs, agree, candidates, cfg.min_views, cfg.min_joints, cfg.nms_mm,
                                      rematch)
        kept = np.array(sel.accepted, dtype=np.int64)
        support = ((sel.observations.weights > 0).sum(axis=2) >= cfg.min_joints).sum(axis=1)
        if mode == "verify" or not len(kept):
            out = _unrefined(poses[kept], scores[kept], kept, V)
            out.support, out.ghosts, out.duplicates = support, sel.ghosts, sel.duplicates
            return out
        final = self._triangulate(sel.observations, agree_px[kept])
        N = len(kept)
        pts = final.points.reshape(N, J, 3)
        views, rms = final.views.reshape(N, J), final.rms_px.reshape(N, J)
        ok = np.isfinite(pts).all(axis=-1)
        refined = np.where(ok[..., None], pts, poses[kept])
        views, rms = np.where(ok, views, 0), np.where(ok, rms, np.nan)
        # the network's joint, moved by the pose's mean error on its triangulated joints
        prior = _shifted(poses[kept], refined, ok)
        if cfg.prior_mm > 0 and ok.any():
            noise = np.where(ok.reshape(-1), np.repeat(view_noise_px(views, rms), J), np.nan)  # triangulated only
            fused = with_prior(self.cams, refined.reshape(N * J, 3), final.used, prior.reshape(N * J, 3), noise,
                               cfg.prior_mm)
            refined = fused.reshape(N, J, 3)
            rms = np.where(ok, self._rms_px(sel.observations, final.used, fused).reshape(N, J), np.nan)
        if cfg.single_view_rays and not ok.all():
            # a joint no two views agree on but one observes: onto that view's ray, at the depth
            # of the prior
            o = _own_observations(obs, kept, sel.observations)
            rest = ~ok
            ray, _ = onto_rays(self.cams, o.pixels.transpose(0, 2, 1, 3)[rest], o.weights.transpose(0, 2, 1)[rest],
                               prior[rest])
            on_ray = np.zeros_like(ok)
            on_ray[rest] = np.isfinite(ray).all(axis=-1)
            refined[on_ray] = ray[on_ray[rest]]
            views, rms = np.where(on_ray, 1, views), np.where(on_ray, 0.0, rms)
        return RefinedPoses(refined, scores[kept], kept, views, rms, support, sel.ghosts, sel.duplicates,
                            refined=True)

    def _rms_px(self, obs: Observations, used: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``(K * J,)`` the RMS reprojection error of ``points`` ``(K * J, 3)`` in their ``used``
        views ``(K * J, V)`` against the observations ``(K, V, J)``, pixels (NaN: no view)."""
        K, V, J = obs.weights.shape
        seen = obs.pixels.transpose(0, 2, 1, 3).reshape(K * J, V, 2)
        pixels, _ = project_pixels(self.cams, points)
        err = np.where(used, np.linalg.norm(np.nan_to_num(pixels - seen), axis=-1), 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt((err ** 2).sum(axis=1) / used.sum(axis=1))

    def _triangulate(self, obs: Observations, agree_px: np.ndarray, steps: int | None = None) -> Triangulation:
        K, V, J = obs.weights.shape
        pixels = obs.pixels.transpose(0, 2, 1, 3).reshape(K * J, V, 2)
        weights = obs.weights.transpose(0, 2, 1).reshape(K * J, V)
        gate = np.repeat(agree_px, J, axis=0)                                    # (K * J, V)
        return triangulate(self.cams, pixels, weights, gate, self.config.gauss_newton_steps if steps is None else steps)


def refine_poses(poses: np.ndarray, scores: np.ndarray, rig: CameraRig, evidence: Evidence | None,
                 skeleton: str, mode: str = "full", config: RefineConfig | None = None) -> RefinedPoses:
    """Verifies and refines one frame's candidate poses with that frame's 2D evidence.

    Args:
        poses: ``(K, J, 3)`` world mm, the network's valid detections.
        scores: ``(K,)`` their scores.
        rig: the cameras.
        evidence: the frame's :class:`KeypointEvidence` or :class:`HeatmapEvidence` (None: the
            poses pass unchanged).
        skeleton: the poses' skeleton name (its left/right pairs are matched both ways).
        mode: ``"full"``, ``"verify"`` or ``"none"`` (see the package docstring).
        config: the :class:`RefineConfig`.

    Returns:
        The :class:`RefinedPoses`, best first.

    Raises:
        ValueError: a mode not in :data:`REFINE_MODES`, or evidence that does not fit the rig or
            the skeleton.
    """
    return Refiner(rig, skeleton, config)(poses, scores, evidence, mode)


def frame_evidence(skeleton: str, geometry: HeatmapGeometry | Sequence[HeatmapGeometry] | None,
                   heatmaps: np.ndarray | None = None, detections: Sequence[np.ndarray] | None = None,
                   source_skeleton: str | None = None, min_score: float = 0.1,
                   peak_offset: float = 0.0) -> Evidence | None:
    """A frame's evidence: its 2D detections (``(P_v, J_src, 3)`` per view, skeleton
    ``source_skeleton``) when it has them, else its heatmaps ``(V, H, W, J)`` with their
    ``geometry``; None when it has neither."""
    if detections is not None and source_skeleton is not None:
        return KeypointEvidence.from_detections(detections, source_skeleton, skeleton, min_score)
    if heatmaps is not None and geometry is not None:
        return HeatmapEvidence(np.asarray(heatmaps), geometry, peak_offset)
    return None
