"""Multi-person 3D tracking: stable person ids across frames.

:class:`PoseTracker` takes each frame's detected 3D poses (world mm) and returns one id per
detection (``None`` while a track is still tentative). Per frame:

1. **Predict** every track's root with a constant-velocity Kalman filter (state: position and
   velocity per axis, white-noise acceleration ``acceleration_mm_s2``; the frame gap, from the frame
   numbers and ``fps``, sets the time step, so a skipped frame is predicted over two steps).
2. **Cost** of track ``i`` and detection ``j``: the squared Mahalanobis distance ``d^2`` of the
   detected root from the predicted one under the innovation covariance ``S``, plus ``3 ln(S / r^2)``
   (the log-likelihood's normaliser: a coasting track with a wide gate does not win a detection
   from a certain one just because its gate is wide), plus ``bone_weight * (e / bone_sigma_mm)^2``,
   where ``e`` is the median over the limbs of the absolute difference between the detection's
   bone lengths and the track's running bone lengths (the median ignores a few outlier joints), plus
   ``shape_weight * (m / shape_sigma_mm)^2``, where ``m`` is the median joint distance between the
   detection and the track's last pose, both relative to their roots (heading and posture: a new
   person appearing where a missed one was predicted rarely stands and faces the same way).
3. **Gates**: a pair is impossible when ``d > gate``, the root distance exceeds ``max_gate_mm``,
   the bone-length difference exceeds ``bone_gate`` of the track's mean bone length, or ``m``
   exceeds ``shape_gate_mm``.
4. **Association**: Hungarian assignment (:func:`scipy.optimize.linear_sum_assignment`), first of
   the confirmed tracks, then of the tentative tracks to the detections left over.
5. **Birth and death**: an unmatched detection (score >= ``birth_min_score``) starts a tentative
   track; a tentative track is confirmed after ``min_hits`` hits (and then gets the next integer
   id; ids are never reused) and dropped after more than ``max_tentative_misses`` misses; a
   confirmed track dies after more than ``max_misses`` consecutive misses, or more than
   ``coast_per_hit`` times its hits (it coasts on its motion
   model meanwhile, with a gate that widens as its uncertainty grows).

Bone lengths come from the skeleton's limbs (:mod:`fastervoxelpose.core.skeletons`); joints may be NaN
(missing). The root of a detection is given (the model's proposal centre) or, by default, the
skeleton's mid-hip (the mean of the hips).

:mod:`fastervoxelpose.evaluation.tracking` measures id switches and CLEAR-MOT scores of this tracker on
synthetic sequences made from real mocap trajectories (docs/TRACKING.md).
"""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from ..core.skeletons import Skeleton, get_skeleton, pose_root

__all__ = ["TrackerConfig", "Track", "PoseTracker", "model_skeleton"]

_IMPOSSIBLE = 1e12


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of :class:`PoseTracker` (defaults: 30 fps video of walking people, detections
    with a few cm of error).

    Attributes:
        fps: frames per second of the frame numbers given to :meth:`PoseTracker.update`.
        acceleration_mm_s2: standard deviation of the root's white-noise acceleration.
        measurement_mm: standard deviation of a detected root, per axis.
        initial_speed_mm_s: standard deviation of a new track's unknown velocity, per axis.
        gate: largest Mahalanobis distance of a detection from a track's predicted root.
        max_gate_mm: largest Euclidean root distance of a match, whatever the uncertainty.
        bone_weight: weight of the bone-length term in the cost (0: position only).
        bone_sigma_mm: typical median absolute bone-length error of one detection.
        bone_gate: largest median absolute bone-length difference of a match, as a fraction of the
            track's mean bone length (``inf``: no bone gate).
        bone_memory: the running bone lengths average about this many recent hits.
        shape_weight: weight of the body-shape term: the median joint distance between the
            detection and the track's last pose, both relative to their roots (orientation and
            posture; 0: off).
        shape_sigma_mm: typical shape distance of the same person in consecutive frames.
        shape_gate_mm: largest shape distance of a match (``inf``: no shape gate). Both shape
            scales grow as ``sqrt(1 + misses)`` for a track unseen for ``misses`` frames.
        min_hits: hits that confirm a track (1: every detection gets an id at once).
        max_tentative_misses: misses that drop a tentative track when exceeded.
        max_misses: consecutive misses that end a confirmed track when exceeded.
        coast_per_hit: a confirmed track with ``hits`` hits coasts at most ``coast_per_hit * hits``
            missed frames (and at most ``max_misses``): a young track (a false positive that was
            confirmed) dies fast, an established one survives an occlusion.
        birth_min_score: detections below this score start no track (they may still continue one).
    """

    fps: float = 30.0
    acceleration_mm_s2: float = 4000.0
    measurement_mm: float = 40.0
    initial_speed_mm_s: float = 1000.0
    gate: float = 8.0
    max_gate_mm: float = 1000.0
    bone_weight: float = 1.0
    bone_sigma_mm: float = 30.0
    bone_gate: float = 0.5
    bone_memory: int = 30
    shape_weight: float = 1.0
    shape_sigma_mm: float = 60.0
    shape_gate_mm: float = 300.0
    min_hits: int = 3
    max_tentative_misses: int = 0
    max_misses: int = 30
    coast_per_hit: float = 5.0
    birth_min_score: float = float("-inf")

    def __post_init__(self) -> None:
        positive = ("fps", "acceleration_mm_s2", "measurement_mm", "initial_speed_mm_s", "gate", "max_gate_mm",
                    "bone_sigma_mm", "bone_gate", "shape_sigma_mm", "shape_gate_mm", "coast_per_hit")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and not math.isnan(value)):
                raise ValueError(f"TrackerConfig.{name}: expected a positive number, got {value!r}")
        for name in ("bone_weight", "shape_weight"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0):
                raise ValueError(f"TrackerConfig.{name}: expected a number >= 0, got {value!r}")
        for name, low in (("bone_memory", 1), ("min_hits", 1), ("max_tentative_misses", 0), ("max_misses", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"TrackerConfig.{name}: expected an integer >= {low}, got {value!r}")


@dataclass
class Track:
    """One track's state (read it; :class:`PoseTracker` owns and updates it).

    ``id`` is ``None`` until the track is confirmed. ``position`` / ``velocity`` (mm, mm/s) are the
    Kalman estimate at ``frame``; ``covariance`` the per-axis 2x2 covariance of (position, velocity);
    ``pose`` / ``root`` the last matched detection ``(J, 3)`` and its root; ``bone_lengths`` the
    running mean per limb."""

    key: int
    id: int | None
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    pose: np.ndarray
    root: np.ndarray
    bone_lengths: np.ndarray
    frame: int
    hits: int = 1
    misses: int = 0
    age: int = 1

    @property
    def confirmed(self) -> bool:
        return self.id is not None


def model_skeleton(name: str, num_joints: int) -> Skeleton:
    """The named skeleton when it is known and has ``num_joints`` joints; otherwise (a custom
    joint set) ``num_joints`` anonymous joints without limbs: tracking then uses the roots and the
    body shape only, no bone lengths."""
    try:
        sk = get_skeleton(name)
    except ValueError:
        sk = None
    if sk is not None and sk.num_joints == num_joints:
        return sk
    return Skeleton(str(name), tuple(f"joint{i}" for i in range(num_joints)), ())


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silences numpy's 'mean of empty slice' warning (all-NaN rows give NaN, which we handle)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        yield


class PoseTracker:
    """Stable ids for 3D poses across frames (see the module docstring for the method).

    Args:
        skeleton: the joint set of the poses (its limbs give the bone lengths), a name such as
            ``"coco17"`` / ``"panoptic15"`` or a :class:`~fastervoxelpose.core.skeletons.Skeleton`.
        config: a :class:`TrackerConfig`.

    Example::

        tracker = PoseTracker("coco17")
        for frame, poses in enumerate(stream):       # poses (N, 17, 3) world mm
            ids = tracker.update(poses, frame=frame)  # [int | None] * N
    """

    def __init__(self, skeleton: str | Skeleton, config: TrackerConfig | None = None):
        if config is None:
            config = TrackerConfig()
        if not isinstance(config, TrackerConfig):
            raise ValueError(f"config: expected a TrackerConfig, got {type(config).__name__}")
        self.skeleton = get_skeleton(skeleton)
        self.config = config
        self._limbs = np.asarray(self.skeleton.limbs, dtype=np.int64).reshape(-1, 2)
        self._tracks: list[Track] = []
        self._next_id = 0
        self._next_key = 0
        self._frame: int | None = None

    # --- public -------------------------------------------------------------------------------
    @property
    def tracks(self) -> list[Track]:
        """The live tracks (confirmed and tentative), oldest first."""
        return list(self._tracks)

    @property
    def confirmed_tracks(self) -> list[Track]:
        return [t for t in self._tracks if t.confirmed]

    def reset(self) -> None:
        """Forgets every track; ids restart at 0."""
        self._tracks.clear()
        self._next_id = 0
        self._next_key = 0
        self._frame = None

    def update(self, poses: Any, roots: Any = None, scores: Any = None, frame: int | None = None) -> list[int | None]:
        """Associates one frame's detections with the tracks and returns their ids.

        Args:
            poses: ``(N, J, 3)`` detected poses, world mm (NaN for missing joints); N may be 0.
            roots: ``(N, 3)`` the detections' roots (default: their
                :func:`~fastervoxelpose.core.skeletons.pose_root`).
            scores: ``(N,)`` detection scores, for ``birth_min_score`` (default: all 1).
            frame: this frame's number, increasing (default: the previous frame + 1).

        Returns:
            one entry per detection: the id of its confirmed track, or ``None`` (tentative track,
            or a detection that started no track).
        """
        poses_a, roots_a, scores_a = self._check(poses, roots, scores)
        frame = self._check_frame(frame)
        dt = 0.0 if self._frame is None else (frame - self._frame) / self.config.fps
        self._frame = frame
        for track in self._tracks:
            self._predict(track, dt, frame)
        bones = self._bone_lengths(poses_a)
        n = len(poses_a)
        assigned: dict[int, Track] = {}
        free = list(range(n))
        for group in ([t for t in self._tracks if t.confirmed], [t for t in self._tracks if not t.confirmed]):
            if not group or not free:
                continue
            cost = self._cost(group, roots_a[free], bones[free], poses_a[free])
            rows, cols = linear_sum_assignment(cost)
            taken = set()
            for r, c in zip(rows, cols):
                if cost[r, c] < _IMPOSSIBLE:
                    assigned[free[c]] = group[r]
                    taken.add(free[c])
            free = [j for j in free if j not in taken]
        matched_keys = set()
        for j, track in assigned.items():
            self._correct(track, roots_a[j], poses_a[j], bones[j])
            matched_keys.add(track.key)
        survivors = []
        for track in self._tracks:
            if track.key not in matched_keys:
                track.misses += 1
                cfg = self.config
                limit = min(cfg.max_misses, int(cfg.coast_per_hit * track.hits)) if track.confirmed \
                    else cfg.max_tentative_misses
                if track.misses > limit:
                    continue
            survivors.append(track)
        self._tracks = survivors
        for j in free:
            if scores_a[j] >= self.config.birth_min_score and np.all(np.isfinite(roots_a[j])):
                assigned[j] = self._birth(roots_a[j], poses_a[j], bones[j], frame)
        ids: list[int | None] = []
        for j in range(n):
            owner = assigned.get(j)
            ids.append(None if owner is None else owner.id)
        return ids

    # --- the filter -------------------------------------------------------------------------------
    def _predict(self, track: Track, dt: float, frame: int) -> None:
        if dt > 0:
            q = self.config.acceleration_mm_s2 ** 2
            F = np.array([[1.0, dt], [0.0, 1.0]])
            Q = q * np.array([[dt ** 4 / 4, dt ** 3 / 2], [dt ** 3 / 2, dt ** 2]])
            track.position = track.position + dt * track.velocity
            track.covariance = F @ track.covariance @ F.T + Q
        track.frame = frame
        track.age += 1

    def _correct(self, track: Track, root: np.ndarray, pose: np.ndarray, bones: np.ndarray) -> None:
        P = track.covariance
        S = P[0, 0] + self.config.measurement_mm ** 2
        gain = P[:, 0] / S
        residual = root - track.position
        track.position = track.position + gain[0] * residual
        track.velocity = track.velocity + gain[1] * residual
        track.covariance = P - np.outer(gain, P[0])
        track.pose = pose.copy()
        track.root = root.copy()
        weight = 1.0 / min(track.hits + 1, self.config.bone_memory)
        have, known = np.isfinite(bones), np.isfinite(track.bone_lengths)
        both = have & known
        track.bone_lengths[both] += weight * (bones[both] - track.bone_lengths[both])
        track.bone_lengths[have & ~known] = bones[have & ~known]
        track.hits += 1
        track.misses = 0
        if track.id is None and track.hits >= self.config.min_hits:
            track.id = self._next_id
            self._next_id += 1

    def _birth(self, root: np.ndarray, pose: np.ndarray, bones: np.ndarray, frame: int) -> Track:
        cfg = self.config
        covariance = np.diag([cfg.measurement_mm ** 2, cfg.initial_speed_mm_s ** 2])
        track = Track(key=self._next_key, id=None, position=root.astype(np.float64).copy(), velocity=np.zeros(3),
                      covariance=covariance, pose=pose.copy(), root=root.astype(np.float64).copy(),
                      bone_lengths=bones.copy(), frame=frame)
        self._next_key += 1
        if cfg.min_hits <= 1:
            track.id = self._next_id
            self._next_id += 1
        self._tracks.append(track)
        return track

    def _cost(self, tracks: Sequence[Track], roots: np.ndarray, bones: np.ndarray, poses: np.ndarray) -> np.ndarray:
        cfg = self.config
        r2 = cfg.measurement_mm ** 2
        predicted = np.stack([t.position for t in tracks])  # (T, 3)
        S = np.array([t.covariance[0, 0] + r2 for t in tracks])  # (T,)
        diff = roots[None, :, :] - predicted[:, None, :]
        dist2 = np.sum(diff ** 2, axis=-1)  # (T, D)
        maha2 = dist2 / S[:, None]
        cost = maha2 + 3.0 * np.log(S / r2)[:, None]
        ok = np.isfinite(maha2) & (maha2 <= cfg.gate ** 2) & (dist2 <= cfg.max_gate_mm ** 2)
        if cfg.shape_weight > 0 or math.isfinite(cfg.shape_gate_mm):
            local = poses - roots[:, None, :]  # (D, J, 3)
            track_local = np.stack([t.pose - t.root for t in tracks])  # (T, J, 3)
            with _quiet():
                shape = np.nanmedian(np.linalg.norm(local[None] - track_local[:, None], axis=-1), axis=-1)  # (T, D)
            known = np.isfinite(shape)
            shape0 = np.where(known, shape, 0.0)
            # posture drifts while a track is unseen: the scale grows with the frames missed
            grow = np.sqrt(1.0 + np.array([t.misses for t in tracks], dtype=np.float64))[:, None]
            cost = cost + cfg.shape_weight * (shape0 / (cfg.shape_sigma_mm * grow)) ** 2
            ok &= ~known | (shape0 <= cfg.shape_gate_mm * grow)
        if len(self._limbs):
            track_bones = np.stack([t.bone_lengths for t in tracks])  # (T, B)
            delta = np.abs(bones[None, :, :] - track_bones[:, None, :])
            with _quiet():
                err = np.nanmedian(delta, axis=-1)  # (T, D), NaN when no bone is known on both sides
                scale = np.nanmean(track_bones, axis=-1)  # (T,)
            known = np.isfinite(err)
            err0 = np.where(known, err, 0.0)
            cost = cost + cfg.bone_weight * (err0 / cfg.bone_sigma_mm) ** 2
            if math.isfinite(cfg.bone_gate):
                with np.errstate(invalid="ignore"):
                    ok &= ~known | (err0 <= cfg.bone_gate * scale[:, None])
        return np.where(ok, cost, _IMPOSSIBLE)

    def _bone_lengths(self, poses: np.ndarray) -> np.ndarray:
        if not len(self._limbs):
            return np.zeros((len(poses), 0))
        a, b = poses[:, self._limbs[:, 0]], poses[:, self._limbs[:, 1]]
        return np.linalg.norm(a - b, axis=-1)  # NaN where a joint is missing

    # --- input checks -----------------------------------------------------------------------------
    def _check(self, poses: Any, roots: Any, scores: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        J = self.skeleton.num_joints
        try:
            p = np.asarray(poses, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"poses: expected an array (N, {J}, 3) of world mm, got {type(poses).__name__}") from exc
        if p.ndim == 1 and p.size == 0:
            p = p.reshape(0, J, 3)
        if p.ndim != 3 or p.shape[1:] != (J, 3):
            raise ValueError(f"poses: expected shape (N, {J}, 3) for the {self.skeleton.name} skeleton, "
                             f"got {p.shape}")
        if np.isinf(p).any():
            raise ValueError("poses: expected finite values or NaN (missing joints), got infinities")
        n = len(p)
        if roots is None:
            r = pose_root(p, self.skeleton)
        else:
            r = np.asarray(roots, dtype=np.float64)
            if r.shape != (n, 3):
                raise ValueError(f"roots: expected shape ({n}, 3) (one root per pose), got {r.shape}")
        if scores is None:
            s = np.ones(n)
        else:
            s = np.asarray(scores, dtype=np.float64)
            if s.shape != (n,):
                raise ValueError(f"scores: expected shape ({n},) (one score per pose), got {s.shape}")
        return p, r, s

    def _check_frame(self, frame: int | None) -> int:
        if frame is None:
            return 0 if self._frame is None else self._frame + 1
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
            raise ValueError(f"frame: expected an integer frame number, got {frame!r}")
        frame = int(frame)
        if self._frame is not None and frame <= self._frame:
            raise ValueError(f"frame: expected a number after the previous frame {self._frame}, got {frame} "
                             "(call reset() to start a new sequence)")
        return frame
