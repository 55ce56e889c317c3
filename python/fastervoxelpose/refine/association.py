"""Association of each 3D pose with the 2D evidence of every view.

* Keypoints (:class:`KeypointEvidence`): each view's 2D people are compared with the pose's
  reprojection (through the camera's distortion): per joint the pixel distance, with each
  left/right pair read both ways (a detector's swapped legs still match), the median over the
  joints both have, divided by the pose's size in that view. :func:`keypoint_costs` gives the
  ``(K, V, P)`` cost table; :func:`keypoint_observations` reads one chosen 2D person per pose and
  view, with its left/right pairs put in the pose's order.
* Heatmaps (:class:`HeatmapEvidence`): per view and joint, the sub-pixel peak of the joint's
  heatmap in a window around the projected joint (:func:`heatmap_observations`).

Both give :class:`Observations`: pixels ``(K, V, J, 2)`` in the original image, weights and the
identity of the 2D evidence used (a 2D person, or a heatmap peak), so that verification can give
each piece of evidence to one pose only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..core import kernels
from ..core.geometry import HeatmapGeometry
from ..io.keypoints import to_model_joints
from ..core.skeletons import SKELETONS, get_skeleton
from .triangulation import RigArrays, project_pixels

__all__ = ["KeypointEvidence", "HeatmapEvidence", "Observations", "pose_pixels", "near_images", "keypoint_costs",
           "keypoint_observations", "heatmap_observations", "flip_pairs"]


@dataclass(frozen=True)
class KeypointEvidence:
    """Each view's 2D people in the model's joints: ``pixels`` ``(V, P, J, 2)`` original-image
    pixels (NaN where missing, or padding: views hold different people counts) and ``scores``
    ``(V, P, J)`` (0 where missing)."""

    pixels: np.ndarray
    scores: np.ndarray

    @classmethod
    def from_detections(cls, views: Sequence[np.ndarray], source: str, target: str,
                        min_score: float = 0.1) -> "KeypointEvidence":
        """Per view detections ``(P_v, J_src, 3)`` (x, y, score) of skeleton ``source`` -> the
        ``target`` (model) skeleton; joints at or below ``min_score`` are missing."""
        J = get_skeleton(target).num_joints
        converted = [to_model_joints(np.asarray(v, dtype=np.float64).reshape(-1, get_skeleton(source).num_joints, 3),
                                     source, target, min_score) for v in views]
        P = max([len(p) for p, _ in converted] + [1])
        pixels = np.full((len(views), P, J, 2), np.nan)
        scores = np.zeros((len(views), P, J))
        for v, (p, s) in enumerate(converted):
            pixels[v, :len(p)] = p
            scores[v, :len(p)] = s
        return cls(pixels, scores)

    @property
    def num_views(self) -> int:
        return self.pixels.shape[0]


@dataclass(frozen=True)
class HeatmapEvidence:
    """Per-view joint heatmaps ``(V, H, W, J)`` (channel-last, as the model takes them) with the
    ``geometry`` of every view (one :class:`HeatmapGeometry`, or one per view).

    ``peak_offset`` (heatmap pixels) is added to every peak: 0 for a 2D network's heatmaps; 0.5
    for heatmaps rendered the reference's way (each Gaussian centred on ``floor(coordinate)``,
    so the true position is half a pixel past the peak on average)."""

    heatmaps: np.ndarray
    geometry: HeatmapGeometry | Sequence[HeatmapGeometry]
    peak_offset: float = 0.0

    def geometries(self) -> list[HeatmapGeometry]:
        if isinstance(self.geometry, HeatmapGeometry):
            return [self.geometry] * self.heatmaps.shape[0]
        return list(self.geometry)

    @property
    def num_views(self) -> int:
        return self.heatmaps.shape[0]


@dataclass
class Observations:
    """Per pose, view and joint: ``pixels`` ``(K, V, J, 2)`` original-image pixels, ``weights``
    ``(K, V, J)`` (the 2D confidence, 0 = no observation) and ``keys`` ``(K, V, J)`` int64, the
    identity of the 2D evidence used (-1 none): two observations with one key come from the same
    2D person (keypoints) or heatmap peak."""

    pixels: np.ndarray
    weights: np.ndarray
    keys: np.ndarray


def pose_pixels(cams: RigArrays, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses ``(K, J, 3)`` -> their pixels ``(K, V, J, 2)`` in every view, in-front mask
    ``(K, V, J)`` and depth (camera z, mm) ``(K, V, J)``."""
    K, J, _ = poses.shape
    px, z = project_pixels(cams, poses.reshape(-1, 3))
    px = px.reshape(K, J, -1, 2).transpose(0, 2, 1, 3)
    depth = z.reshape(K, J, -1).transpose(0, 2, 1)
    front = (depth > 0) & np.isfinite(px).all(axis=-1)
    return px, front, depth


#: A joint that projects farther than this fraction of the image beyond its border counts as not
#: seen by that view. A lens model's distortion polynomial is fitted inside the image and sends
#: points far outside it anywhere (1e9-1e16 px on a Panoptic HD camera, for a pose beside it):
#: such a pose's size in the view was enormous, its association cost to every 2D person there ~0,
#: and it took 2D people from the poses they belonged to.
IMAGE_MARGIN = 0.5


def near_images(pixels: np.ndarray, image_sizes: Sequence[tuple[int, int] | None],
                margin: float = IMAGE_MARGIN) -> np.ndarray:
    """``(K, V, J, 2)`` pixels -> ``(K, V, J)``: within ``margin`` image sizes of view ``v``'s
    image (``image_sizes[v]``; a view of unknown size bounds nothing)."""
    V = pixels.shape[1]
    if len(image_sizes) != V:
        raise ValueError(f"image_sizes: expected {V}, one per view, got {len(image_sizes)}")
    known = np.array([s is not None for s in image_sizes])
    size = np.array([s if s is not None else (0, 0) for s in image_sizes], dtype=np.float64)   # (V, 2)
    lo = np.where(known[:, None], -margin * size, -np.inf)
    hi = np.where(known[:, None], (1.0 + margin) * size, np.inf)
    with np.errstate(invalid="ignore"):
        return ((pixels >= lo[None, :, None]) & (pixels <= hi[None, :, None])).all(axis=-1)


def pose_sizes(pixels: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(..., J, 2)`` pixels -> ``(...)`` the larger side of their bounding box (0 with < 2 joints)."""
    lo = np.where(valid[..., None], pixels, np.inf).min(axis=-2)
    hi = np.where(valid[..., None], pixels, -np.inf).max(axis=-2)
    side = np.max(hi - lo, axis=-1)
    return np.where(valid.sum(axis=-1) >= 2, side, 0.0)


#: Joint-name parts of the lower body: its left/right pairs are swapped together, apart from the
#: upper body's (a detector swaps the legs alone, or the whole person).
_LOWER_BODY = ("hip", "knee", "ankle", "heel", "toe")


def flip_pairs(skeleton: str) -> np.ndarray:
    """``(L, 3)`` the left/right joint pairs of ``skeleton`` and their group (0 upper body, 1
    lower body); none for a skeleton that is not one of :data:`fastervoxelpose.core.skeletons.SKELETONS`."""
    if skeleton not in SKELETONS:
        return np.zeros((0, 3), dtype=np.int64)
    sk = get_skeleton(skeleton)
    pairs = sorted({(min(i, f), max(i, f)) for i, f in enumerate(sk.flip) if f != i})
    return np.array([(a, b, int(any(part in sk.joints[a] for part in _LOWER_BODY))) for a, b in pairs],
                    dtype=np.int64).reshape(-1, 3)


def _pair_distances(proj: np.ndarray, det: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per joint the distance of the 2D joint to the projection (``proj`` ``(..., J, 2)``, ``det``
    broadcastable), with the left/right pairs of each body group (:func:`flip_pairs`) read the
    better way for the group as a whole (its summed distance: the far-apart wrists and ankles
    decide, not the eyes, which a pose's error can cross), and that swap decision ``(..., L)``."""
    d = np.linalg.norm(det - proj, axis=-1)                        # (..., J)
    if not len(pairs):
        return d, np.zeros(d.shape[:-1] + (0,), dtype=bool)
    a, b, group = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    da_b = np.linalg.norm(det[..., b, :] - proj[..., a, :], axis=-1)  # 2D right read as left
    db_a = np.linalg.norm(det[..., a, :] - proj[..., b, :], axis=-1)
    both = np.isfinite(d[..., a]) & np.isfinite(d[..., b]) & np.isfinite(da_b) & np.isfinite(db_a)
    straight = np.where(both, d[..., a] + d[..., b], 0.0)
    crossed = np.where(both, da_b + db_a, 0.0)
    member = group[:, None] == np.arange(2)[None]                  # (L, 2)
    swap_group = (crossed @ member) < (straight @ member)          # (..., 2)
    swap = both & (swap_group @ member.T.astype(np.int64) > 0)
    out = d.copy()
    out[..., a] = np.where(swap, da_b, d[..., a])
    out[..., b] = np.where(swap, db_a, d[..., b])
    return out, swap


def keypoint_costs(proj: np.ndarray, front: np.ndarray, evidence: KeypointEvidence, pairs: np.ndarray,
                   min_joints: int) -> np.ndarray:
    """The association cost of every pose, view and 2D person ``(K, V, P)``: the median over the
    shared joints of the pixel distance (left/right pairs read the better way), divided by the
    pose's size in the view; inf where they share fewer than ``min_joints`` joints.

    Args:
        proj, front: the poses' pixels ``(K, V, J, 2)`` and in-front mask (:func:`pose_pixels`).
        evidence: the 2D people.
        pairs: :func:`flip_pairs` of the skeleton.
        min_joints: joints a pose and a 2D person must share.

    Returns:
        ``(K, V, P)`` costs (the Rust core, ``rust/src/association.rs``).
    """
    return kernels.keypoint_costs(np.ascontiguousarray(proj, dtype=np.float64), np.ascontiguousarray(front, dtype=bool),
                                np.ascontiguousarray(evidence.pixels, dtype=np.float64),
                                np.ascontiguousarray(evidence.scores, dtype=np.float64),
                                np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 3), int(min_joints))


def keypoint_observations(proj: np.ndarray, front: np.ndarray, evidence: KeypointEvidence,
                          choice: np.ndarray, pairs: np.ndarray) -> Observations:
    """The 2D person ``choice[k, v]`` (-1: none) as the observations of pose ``k`` in view ``v``,
    with each left/right pair in one order in every view: the order that matches the pose's
    projection in most views (a view that reads a pair crossed is a detector's swap; a pair that
    most views read crossed is the network's). Keys: ``v * P + p``."""
    K, V = choice.shape
    P, J = evidence.pixels.shape[1:3]
    c = np.clip(choice, 0, None)
    det = evidence.pixels[np.arange(V)[None], c]                  # (K, V, J, 2)
    score = evidence.scores[np.arange(V)[None], c]                # (K, V, J)
    det = np.where(score[..., None] > 0, det, np.nan)
    _, swap = _pair_distances(np.where(front[..., None], proj, np.nan), det, pairs)
    if len(pairs):
        # the labels follow the 2D majority: where most views read a pair crossed against the
        # pose, the pose has it crossed (the network's left/right confusion), not the views
        both = (score[:, :, pairs[:, 0]] > 0) & (score[:, :, pairs[:, 1]] > 0) & (choice >= 0)[..., None]
        crossed = (swap & both).sum(axis=1, keepdims=True) * 2 > both.sum(axis=1, keepdims=True)
        swap = np.where(both, swap ^ crossed, False)
        a, b = pairs[:, 0], pairs[:, 1]
        for arr in (det, score):
            left, right = arr[:, :, a].copy(), arr[:, :, b].copy()
            s = swap if arr.ndim == 3 else swap[..., None]
            arr[:, :, a] = np.where(s, right, left)
            arr[:, :, b] = np.where(s, left, right)
    has = (choice >= 0)[..., None] & (score > 0)
    keys = np.where(has, (np.arange(V)[None, :, None] * P + c[..., None]), -1)
    return Observations(np.where(has[..., None], det, np.nan), np.where(has, score, 0.0), keys.astype(np.int64))


def heatmap_observations(proj: np.ndarray, front: np.ndarray, depth: np.ndarray, cams: RigArrays,
                         evidence: HeatmapEvidence, min_peak: float, window_mm: float, max_window: int) -> Observations:
    """Per pose, view and joint, the sub-pixel peak of the joint's heatmap in a square window
    around the projected joint.

    The window's half-width is ``window_mm`` at the joint's depth, in heatmap pixels, between 2
    and ``max_window``. The peak is the local maximum of at least ``min_peak`` in the window
    nearest to the projected joint (the heatmaps hold every person; the highest peak in the
    window may be another person's joint); its position is refined by
    a parabola through the logarithms of its neighbours (exact for a Gaussian; float64), moved by
    ``evidence.peak_offset`` and mapped back to the original image. Weight: the peak value.
    Keys: the peak's flat index in the ``(V, H, W, J)`` heatmaps. Heatmaps that are not float32
    are read as float32 (a copy)."""
    hm = np.asarray(evidence.heatmaps)
    V, H, W, J = hm.shape
    K = proj.shape[0]
    geos = evidence.geometries()
    hp = np.stack([geos[v].image_to_heatmap_points(proj[:, v].reshape(-1, 2)).reshape(K, J, 2) for v in range(V)],
                  axis=1)                                                   # (K, V, J, 2) heatmap coords
    inside = front & np.isfinite(hp).all(axis=-1) & (hp[..., 0] > -0.5) & (hp[..., 0] < W - 0.5) \
        & (hp[..., 1] > -0.5) & (hp[..., 1] < H - 0.5)
    scale = np.array([abs(float(g.image_to_heatmap[0, 0])) for g in geos])   # heatmap px per image px
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = cams.focal[:, 0][None, :, None] * scale[None, :, None] * window_mm / np.where(front, depth, np.inf)
    radius = np.clip(np.round(np.nan_to_num(reach)), 2, max_window).astype(np.int64)   # (K, V, J)
    # the window search and the sub-pixel vertex run in the Rust core (rust/src/heatmap_peaks.rs)
    positions, peak, keys = kernels.heatmap_peaks(np.ascontiguousarray(hm, dtype=np.float32),
                                                np.ascontiguousarray(hp), np.ascontiguousarray(radius),
                                                np.ascontiguousarray(inside),
                                                float(min_peak))
    good = keys >= 0
    coords = positions + evidence.peak_offset
    pixels = np.stack([geos[v].heatmap_to_image_points(coords[:, v].reshape(-1, 2)).reshape(K, J, 2)
                       for v in range(V)], axis=1)
    return Observations(np.where(good[..., None], pixels, np.nan), peak, keys)
