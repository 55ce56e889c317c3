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

from ..core.geometry import HeatmapGeometry
from ..io.keypoints import to_model_joints
from ..core.skeletons import SKELETONS, get_skeleton
from .triangulation import RigArrays, project_pixels

__all__ = ["KeypointEvidence", "HeatmapEvidence", "Observations", "pose_pixels", "keypoint_costs",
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
    """
    det = np.where(evidence.scores[..., None] > 0, evidence.pixels, np.nan)   # (V, P, J, 2)
    p = np.where(front[..., None], proj, np.nan)[:, :, None]                   # (K, V, 1, J, 2)
    d, _ = _pair_distances(p, det[None], pairs)                                # (K, V, P, J)
    size = pose_sizes(proj, front)[:, :, None]                                 # (K, V, 1)
    shared = np.isfinite(d).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        med = np.nanmedian(np.where(shared[..., None] > 0, d, 0.0), axis=-1) / size
    return np.where((shared >= min_joints) & (size > 0), med, np.inf)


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
    a parabola through the logarithms of its neighbours (exact for a Gaussian), moved by
    ``evidence.peak_offset`` and mapped back to the original image. Weight: the peak value.
    Keys: the peak's flat index in the ``(V, H, W, J)`` heatmaps."""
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
    r = int(max_window) + 1                     # one pixel more: the neighbours of the window's border
    offsets = np.arange(-r, r + 1)
    S = 2 * r + 1
    centre = np.where(inside[..., None], np.round(np.nan_to_num(hp)), -10 * r).astype(np.int64)   # (K, V, J, 2)
    xs = centre[..., 0, None] + offsets                                    # (K, V, J, S)
    ys = centre[..., 1, None] + offsets
    in_win = np.abs(offsets) <= radius[..., None] + 1
    okx = in_win & (xs >= 0) & (xs < W)
    oky = in_win & (ys >= 0) & (ys < H)
    vidx = np.arange(V)[None, :, None, None, None]
    jidx = np.arange(J)[None, None, :, None, None]
    vals = hm[vidx, np.clip(ys, 0, H - 1)[..., :, None], np.clip(xs, 0, W - 1)[..., None, :], jidx]  # (K,V,J,S,S)
    vals = np.where(oky[..., :, None] & okx[..., None, :], vals, -1.0)
    # local maxima (>= their 8 neighbours) inside the window proper; of those the nearest to the
    # projected joint (the highest may be another person's joint, the heatmaps hold everyone)
    padded = np.pad(vals, [(0, 0)] * 3 + [(1, 1), (1, 1)], constant_values=-1.0)
    peak_mask = vals >= min_peak
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if dy != 1 or dx != 1:
                peak_mask &= vals >= padded[..., dy:dy + S, dx:dx + S]
    core = (np.abs(offsets) <= radius[..., None])
    peak_mask &= core[..., :, None] & core[..., None, :] & (vals > -1.0)
    d2 = (xs - hp[..., 0, None])[..., None, :] ** 2 + (ys - hp[..., 1, None])[..., :, None] ** 2
    d2 = np.where(peak_mask, d2, np.inf).reshape(K, V, J, S * S)
    flat = d2.argmin(axis=-1)
    found = np.isfinite(np.take_along_axis(d2, flat[..., None], axis=-1)[..., 0])
    iy, ix = flat // S, flat % S
    peak = np.take_along_axis(vals.reshape(K, V, J, S * S), flat[..., None], axis=-1)[..., 0]
    py = np.take_along_axis(ys, iy[..., None], axis=-1)[..., 0]
    px = np.take_along_axis(xs, ix[..., None], axis=-1)[..., 0]
    good = inside & found
    sub = _subpixel(hm, np.clip(px, 0, W - 1), np.clip(py, 0, H - 1))
    coords = np.stack([px, py], axis=-1) + sub + evidence.peak_offset
    pixels = np.stack([geos[v].heatmap_to_image_points(coords[:, v].reshape(-1, 2)).reshape(K, J, 2)
                       for v in range(V)], axis=1)
    keys = ((np.arange(V)[None, :, None] * H + py) * W + px) * J + np.arange(J)[None, None, :]
    return Observations(np.where(good[..., None], pixels, np.nan), np.where(good, peak, 0.0),
                        np.where(good, keys, -1).astype(np.int64))


def _subpixel(hm: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """``(K, V, J, 2)`` sub-pixel offsets of the peaks at integer ``(px, py)``: per axis the vertex
    of the parabola through the logs of the peak and its two neighbours (0 at the border or where
    a neighbour is zero), clipped to half a pixel."""
    V, H, W, J = hm.shape
    v = np.arange(V)[None, :, None]
    j = np.arange(J)[None, None, :]
    c = hm[v, py, px, j]
    out = []
    for axis, (n, pos) in enumerate(((W, px), (H, py))):
        lo = np.clip(pos - 1, 0, n - 1)
        hi = np.clip(pos + 1, 0, n - 1)
        a = hm[v, py, lo, j] if axis == 0 else hm[v, lo, px, j]
        b = hm[v, py, hi, j] if axis == 0 else hm[v, hi, px, j]
        ok = (pos > 0) & (pos < n - 1) & (a > 1e-6) & (b > 1e-6) & (c > 1e-6)
        with np.errstate(divide="ignore", invalid="ignore"):
            la, lb, lc = np.log(np.where(ok, a, 1.0)), np.log(np.where(ok, b, 1.0)), np.log(np.where(ok, c, 1.0))
            denom = la - 2 * lc + lb
            delta = np.where(ok & (denom < -1e-12), 0.5 * (la - lb) / np.where(denom < -1e-12, denom, -1.0), 0.0)
        out.append(np.clip(delta, -0.5, 0.5))
    return np.stack(out, axis=-1)
