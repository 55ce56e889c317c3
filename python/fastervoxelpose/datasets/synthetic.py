"""Synthetic multi-person scenes for training and their input heatmaps (docs/METHOD.md §11, §9).

A :class:`SceneGenerator` makes scenes on the fly: scene ``i`` of seed ``s`` is a pure function of
``(s, i)`` (its own ``numpy`` generator), so scenes are reproducible, independent of the order they
are asked for, and never held in memory (iterate :meth:`SceneGenerator.stream`).

Placement (docs/METHOD.md §11.1): the people count is uniform in ``1..max_people``; each person gets a pose
(from a :class:`~fastervoxelpose.datasets.mocap.PosePrior` or a fixed pose array), a rotation uniform in
[-180, 180) deg about the vertical through its root, and up to ``max_trials`` placements: the
root's x, y uniform over the capture space (always for the first person, otherwise with
probability 0.7) or next to a placed person (offset ``N(500, 50)`` mm per axis with a random sign).
A placement is kept when the person's x-y box lies inside the capture space, the root lifted to
z = 1000 mm projects inside at least ``min_views`` images with a 10 px margin, and the box's IoU
with every earlier person's box is below 0.01. When every trial fails the scene stops growing.

Heatmaps (:class:`HeatmapSynthesizer`): the docs/METHOD.md §9.4 amplitude augmentation (per joint ``x (0.9 +
0.03 N)`` with probability 0.6; elbows x0.5 p 0.1, wrists x0.2 p 0.1, other joints x0.5 p 0.05), an
occlusion rectangle that really occludes (it is placed over a person and zeroes every joint channel
inside it, unlike the reference's, which rarely lands on a Gaussian), and detector errors: keypoint
jitter scaled by the person's size, people missed in single views, false-positive people drawn in
one view only, and swapped left/right labels.

Speed: drawing each scene's people straight from a :class:`~fastervoxelpose.datasets.mocap.PosePrior`
augments a handful of poses at a time (about 30 scenes/s/core with heatmaps, Shelf rig). For
training, draw an augmented pool once, ``PosePool(prior.augmented_pool(20000, seed))`` (0.4 s,
8 MB): placement plus heatmaps then run at about 95 scenes/s/core (5 views, 200x152x17).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Protocol, Sequence

import numpy as np

from ..core.cameras import Camera, CameraRig
from ..core.geometry import HeatmapGeometry
from ..core.heatmap_render import image_visibility, render_view
from ..core.skeletons import get_skeleton, pose_root
from ..core.space import Space


class PoseSource(Protocol):
    def sample(self, rng: np.random.Generator, n: int, skeleton: str = ...) -> np.ndarray: ...


@dataclass(frozen=True)
class PosePool:
    """Fixed poses ``(N, J, 3)`` mm (e.g. ``panoptic_training_pose.pkl``), drawn with replacement."""

    poses: np.ndarray

    def sample(self, rng: np.random.Generator, n: int, skeleton: str = "") -> np.ndarray:
        return np.asarray(self.poses, dtype=np.float64)[rng.integers(0, len(self.poses), n)]


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of x-y boxes ``(..., 4)`` = (xmin, ymin, xmax, ymax)."""
    w = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    h = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = w * h
    area = lambda x: (x[..., 2] - x[..., 0]) * (x[..., 3] - x[..., 1])  # noqa: E731
    return inter / np.maximum(area(a) + area(b) - inter, 1e-9)


@dataclass(frozen=True)
class Scene:
    """``poses_mm`` ``(P, J, 3)`` world mm z up; ``index`` and ``seed`` reproduce it."""

    poses_mm: np.ndarray
    seed: int
    index: int
    trials: int = 0

    @property
    def num_people(self) -> int:
        return int(self.poses_mm.shape[0])


@dataclass(frozen=True)
class PlacementRules:
    max_people: int = 10
    neighbour_probability: float = 0.3
    neighbour_offset_mm: tuple[float, float] = (500.0, 50.0)
    max_trials: int = 100
    min_views: int = 2
    root_height_mm: float = 1000.0
    image_margin_px: float = 10.0
    max_iou: float = 0.01


class SceneGenerator:
    """Seeded, streaming scene generator over a rig and a capture :class:`Space`."""

    def __init__(self, poses: PoseSource | np.ndarray, rig: CameraRig, space: Space, skeleton: str = "coco17",
                 rules: PlacementRules = PlacementRules(), seed: int = 0) -> None:
        self.poses = PosePool(np.asarray(poses)) if isinstance(poses, np.ndarray) else poses
        if any(c.image_size is None for c in rig):
            raise ValueError("rig: every camera needs an image_size for the visibility rule")
        self.rig, self.space, self.skeleton, self.rules, self.seed = rig, space, skeleton, rules, seed
        self._bounds = space.bounds_mm

    def rng(self, index: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, index])

    def views_seeing(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)`` points -> ``(N,)`` number of views that see each inside a ``margin`` px border."""
        m = self.rules.image_margin_px
        count = np.zeros(len(points), dtype=int)
        for cam in self.rig:
            px, ok = cam.project(points)
            assert cam.image_size is not None  # checked in __init__
            w, h = cam.image_size
            with np.errstate(invalid="ignore"):
                inside = ok & (px[:, 0] >= m) & (px[:, 0] <= w - 1 - m) & (px[:, 1] >= m) & (px[:, 1] <= h - 1 - m)
            count += inside
        return count

    def scene(self, index: int) -> Scene:
        rng = self.rng(index)
        r = self.rules
        n = int(rng.integers(1, r.max_people + 1))
        candidates = self.poses.sample(rng, n, self.skeleton) if not isinstance(self.poses, PosePool) else \
            self.poses.sample(rng, n)
        (x0, y0, _), (x1, y1, _) = self._bounds
        placed: list[np.ndarray] = []
        boxes: list[np.ndarray] = []
        total_trials = 0
        for k in range(n):
            pose = candidates[k]
            root = pose_root(pose, self.skeleton)
            a = rng.uniform(-np.pi, np.pi)
            c, s = np.cos(a), np.sin(a)
            R = np.array([[c, -s], [s, c]])
            local = pose.copy()
            local[:, :2] = (pose[:, :2] - root[:2]) @ R.T
            # Draw all trials at once (the same stream whatever the outcome), then test in order.
            T = r.max_trials
            uniform = rng.uniform([x0, y0], [x1, y1], size=(T, 2))
            near = rng.random(T) < r.neighbour_probability
            anchor = rng.integers(0, max(len(placed), 1), T)
            offset = rng.normal(r.neighbour_offset_mm[0], r.neighbour_offset_mm[1], (T, 2)) * \
                rng.choice([-1.0, 1.0], size=(T, 2))
            if placed:
                roots = np.stack([pose_root(p, self.skeleton)[:2] for p in placed])
                centres = np.where(near[:, None], roots[anchor] + offset, uniform)
            else:
                centres = uniform
            lo, hi = local[:, :2].min(0), local[:, :2].max(0)
            cand_boxes = np.concatenate([centres + lo, centres + hi], axis=1)
            inside = (cand_boxes[:, 0] >= x0) & (cand_boxes[:, 1] >= y0) & (cand_boxes[:, 2] <= x1) & (cand_boxes[:, 3] <= y1)
            if boxes:
                iou_ok = np.all(box_iou(cand_boxes[:, None], np.stack(boxes)[None]) < r.max_iou, axis=1)
            else:
                iou_ok = np.ones(T, dtype=bool)
            ok = inside & iou_ok
            if ok.any():
                roots3 = np.concatenate([centres, np.full((T, 1), r.root_height_mm)], axis=1)
                views = np.zeros(T, dtype=int)
                views[ok] = self.views_seeing(roots3[ok])
                ok &= views >= r.min_views
            if not ok.any():
                total_trials += T
                break
            t = int(np.argmax(ok))
            total_trials += t + 1
            person = local.copy()
            person[:, :2] += centres[t]
            placed.append(person)
            boxes.append(cand_boxes[t])
        J = candidates.shape[1]
        poses = np.stack(placed) if placed else np.zeros((0, J, 3))
        return Scene(poses, self.seed, index, total_trials)

    def stream(self, start: int = 0, count: int | None = None, step: int = 1) -> Iterator[Scene]:
        """Scenes ``start, start + step, ...`` (``count`` of them, forever when None), one at a
        time. ``step`` shards the stream, e.g. ``stream(worker_id, None, num_workers)``."""
        k = 0
        while count is None or k < count:
            yield self.scene(start + k * step)
            k += 1


@dataclass(frozen=True)
class DetectorErrors:
    """Per person and view unless noted. ``jitter`` is a fraction of the person's box size."""

    jitter: float = 0.01
    outlier_probability: float = 0.01
    outlier_jitter: float = 0.15
    miss_probability: float = 0.05
    false_positive_rate: float = 0.2       # Poisson mean of extra people per view
    swap_probability: float = 0.03


@dataclass(frozen=True)
class HeatmapAugmentation:
    """docs/METHOD.md §9.4 amplitude augmentation and an occlusion that really occludes."""

    amplitude_probability: float = 0.6
    amplitude_mean: float = 0.9
    amplitude_std: float = 0.03
    elbow: tuple[float, float] = (0.5, 0.1)       # factor, probability
    wrist: tuple[float, float] = (0.2, 0.1)
    other: tuple[float, float] = (0.5, 0.05)
    occlusion_probability: float = 0.3            # per person and view
    occlusion_size: tuple[float, float] = (0.2, 0.6)  # rectangle side / person box side


@dataclass
class HeatmapSynthesizer:
    """Renders a :class:`Scene` into ``(V, H, W, J)`` float32 heatmaps with augmentation and
    detector errors. ``augment=None`` and ``errors=None`` give the clean 'gt' heatmaps (docs/METHOD.md §9.2)."""

    rig: CameraRig
    geometries: Sequence[HeatmapGeometry]
    skeleton: str = "coco17"
    sigma: float = 3.0
    augment: HeatmapAugmentation | None = field(default_factory=HeatmapAugmentation)
    errors: DetectorErrors | None = field(default_factory=DetectorErrors)
    false_positive_poses: PoseSource | None = None

    def __post_init__(self) -> None:
        sk = get_skeleton(self.skeleton)
        self._flip = np.asarray(sk.flip)
        self._elbows = [sk.index(n) for n in ("l_elbow", "r_elbow")]
        self._wrists = [sk.index(n) for n in ("l_wrist", "r_wrist")]
        self._J = sk.num_joints

    def _amplitude(self, rng: np.random.Generator, P: int) -> np.ndarray:
        a = self.augment
        amp = np.ones((P, self._J))
        if a is None or P == 0:
            return amp
        scale = np.where(rng.random((P, self._J)) < a.amplitude_probability,
                         a.amplitude_mean + a.amplitude_std * rng.standard_normal((P, self._J)), 1.0)
        amp *= scale
        factor = np.full(self._J, a.other[0]); prob = np.full(self._J, a.other[1])
        factor[self._elbows], prob[self._elbows] = a.elbow
        factor[self._wrists], prob[self._wrists] = a.wrist
        amp *= np.where(rng.random((P, self._J)) < prob, factor, 1.0)
        return amp

    def render(self, scene: Scene, rng: np.random.Generator | None = None) -> np.ndarray:
        """``(V, H, W, J)`` float32; ``rng`` defaults to one seeded from the scene."""
        return self.render_with_keypoints(scene, rng)[0]

    def render_with_keypoints(self, scene: Scene, rng: np.random.Generator | None = None
                              ) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """:meth:`render`'s heatmaps and, per view, the 2D people they were drawn from: what a
        keypoint detector with the same errors would report, ``(P_v, J, 2)`` original-image pixels
        (NaN where a joint is not drawn: outside the image, missed or occluded) and ``(P_v, J)``
        scores (the Gaussians' amplitudes; 0 where not drawn). False positives included."""
        if rng is None:
            rng = np.random.default_rng([scene.seed, scene.index, 1])
        sizes = {g.heatmap_size for g in self.geometries}
        if len(sizes) != 1:
            raise ValueError(f"geometries: expected one heatmap size, got {sorted(sizes)}")
        w, h = sizes.pop()
        V, P = len(self.rig), scene.num_people
        out = np.zeros((V, h, w, self._J), dtype=np.float32)
        keypoints: list[tuple[np.ndarray, np.ndarray]] = []
        e = self.errors
        flat = scene.poses_mm.reshape(-1, 3)
        for v, (cam, geo) in enumerate(zip(self.rig, self.geometries)):
            px, ok = cam.project(flat) if P else (np.zeros((0, 2)), np.zeros(0, bool))
            px = px.reshape(P, self._J, 2)
            vis = ok.reshape(P, self._J)
            if e is not None and P:
                keep = rng.random(P) >= e.miss_probability
                px, vis = px[keep], vis[keep]
            if e is not None and len(px):
                px = self._jitter(px, rng)
                swap = rng.random(len(px)) < e.swap_probability
                px[swap] = px[swap][:, self._flip]
                vis[swap] = vis[swap][:, self._flip]
            if e is not None and self.false_positive_poses is not None:
                fp = self._false_positives(cam, rng)
                if fp is not None:
                    px, vis = np.concatenate([px, fp[0]]), np.concatenate([vis, fp[1]])
            amp = self._amplitude(rng, len(px))
            vis = vis & image_visibility(px, geo)
            hm_pts = geo.image_to_heatmap_points(px.reshape(-1, 2)).reshape(px.shape)
            render_view(hm_pts, (w, h), self.sigma, visible=vis, amplitude=amp, out=out[v])
            drawn = vis.copy()
            if self.augment is not None:
                for (x0, y0), (x1, y1) in self._occlude(out[v], hm_pts, vis, rng):
                    inside = (hm_pts[..., 0] >= x0) & (hm_pts[..., 0] < x1) & (hm_pts[..., 1] >= y0) & \
                        (hm_pts[..., 1] < y1)
                    drawn &= ~inside
            keypoints.append((np.where(drawn[..., None], px, np.nan), np.where(drawn, amp, 0.0)))
        return out, keypoints

    def _jitter(self, px: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        e = self.errors
        if e is None:
            return px
        finite = np.all(np.isfinite(px), axis=-1, keepdims=True)
        hi = np.where(finite, px, -np.inf).max(axis=1)
        lo = np.where(finite, px, np.inf).min(axis=1)
        size = np.where(finite.any(axis=1), hi - lo, 0.0).max(axis=-1)[:, None, None]
        noise = rng.standard_normal(px.shape) * e.jitter * size
        outlier = rng.random(px.shape[:2]) < e.outlier_probability
        noise[outlier] = rng.standard_normal((int(outlier.sum()), 2)) * e.outlier_jitter * np.broadcast_to(
            size, px.shape[:2] + (1,))[outlier]
        return px + noise

    def _false_positives(self, cam: Camera, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        """People seen in this view only: random poses 2-8 m in front of the camera on the floor."""
        if self.errors is None or self.false_positive_poses is None:
            return None
        k = int(rng.poisson(self.errors.false_positive_rate))
        if k == 0:
            return None
        poses = self.false_positive_poses.sample(rng, k, self.skeleton)
        fwd = cam.viewing_direction.copy(); fwd[2] = 0
        fwd /= max(np.linalg.norm(fwd), 1e-9)
        side = np.array([-fwd[1], fwd[0], 0.0])
        dist = rng.uniform(2000, 8000, k)
        lateral = rng.uniform(-0.4, 0.4, k) * dist
        roots = cam.centre[None, :2] + dist[:, None] * fwd[None, :2] + lateral[:, None] * side[None, :2]
        base = pose_root(poses, self.skeleton)
        a = rng.uniform(-np.pi, np.pi, k)
        c, s = np.cos(a), np.sin(a)
        local = poses.copy()
        d = poses[..., :2] - base[:, None, :2]
        local[..., 0] = c[:, None] * d[..., 0] - s[:, None] * d[..., 1] + roots[:, None, 0]
        local[..., 1] = s[:, None] * d[..., 0] + c[:, None] * d[..., 1] + roots[:, None, 1]
        px, ok = cam.project(local.reshape(-1, 3))
        return px.reshape(k, self._J, 2), ok.reshape(k, self._J)

    def _occlude(self, hm: np.ndarray, pts: np.ndarray, vis: np.ndarray,
                 rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
        """Zeroes a rectangle of some people's heatmaps (every channel); returns the rectangles,
        ``((x0, y0), (x1, y1))`` heatmap pixels, end exclusive."""
        a = self.augment
        boxes: list[tuple[np.ndarray, np.ndarray]] = []
        if a is None:
            return boxes
        h, w, _ = hm.shape
        for p in range(len(pts)):
            if not vis[p].any() or rng.random() >= a.occlusion_probability:
                continue
            q = pts[p][vis[p]]
            box = q.max(0) - q.min(0) + 1.0
            centre = q[rng.integers(0, len(q))]
            half = rng.uniform(a.occlusion_size[0], a.occlusion_size[1], size=2) * box / 2
            x0, y0 = np.floor(centre - half).astype(int)
            x1, y1 = np.ceil(centre + half).astype(int) + 1
            hm[max(y0, 0):min(y1, h), max(x0, 0):min(x1, w), :] = 0.0
            boxes.append((np.array([x0, y0]), np.array([x1, y1])))
        return boxes


@dataclass
class SyntheticStream:
    """Training samples on the fly: ``{"heatmaps": (V, H, W, J) float32, "poses_mm": (max_people,
    J, 3) float32 NaN-padded, "num_people": int, "index": int}``; shard with ``worker`` /
    ``num_workers`` (e.g. from ``torch.utils.data.get_worker_info()``)."""

    scenes: SceneGenerator
    heatmaps: HeatmapSynthesizer
    count: int | None = None

    def iterate(self, worker: int = 0, num_workers: int = 1) -> Iterator[dict]:
        M = self.scenes.rules.max_people
        count = None if self.count is None else len(range(worker, self.count, num_workers))
        for scene in self.scenes.stream(worker, count, num_workers):
            poses = np.full((M,) + scene.poses_mm.shape[1:], np.nan, dtype=np.float32)
            poses[: scene.num_people] = scene.poses_mm
            yield {"heatmaps": self.heatmaps.render(scene), "poses_mm": poses,
                   "num_people": scene.num_people, "index": scene.index}

    def __iter__(self) -> Iterator[dict]:
        return self.iterate()
