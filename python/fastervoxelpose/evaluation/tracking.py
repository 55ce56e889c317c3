"""Tracker study: id switches and CLEAR-MOT scores on synthetic sequences made from real mocap.

Sequences (:func:`make_sequence`): ``people`` people, each replaying a random window of a real CMU
mocap trial (walking, start-walk-stop, hopping, jumping; world trajectories kept, played at 30 fps)
with a random body size (x 0.85-1.15), heading and placement so that the paths cross near the
centre of the space; each person enters and leaves at random times. Then whole trajectories are
shifted (rigidly, in x-y) until every pair of co-present people stays at least
``min_separation_mm`` apart (root to root, x-y) and the closest pair comes within 2 cm of it, so a
sequence's closest approach *is* the separation under study.

Detections (:func:`detect`, :class:`DetectionNoise`): per person and frame a root error (shared
by all joints and by the detection's root, which stands for the model's proposal centre, estimated
apart from the joints) and a per-joint error, joint outliers, missed detections in bursts (a
two-state Markov chain), and false positives: real mocap poses at random places in the space.

Scores (:func:`clear_mot`): per frame, ground-truth people are matched to the tracker's
confirmed hypotheses by root distance (<= ``threshold_mm``, previous correspondences kept while
valid, the rest by Hungarian assignment); an id switch is a ground-truth person matched to a
different id than at its last match. MOTA = 1 - (misses + false positives + id switches) /
ground-truth count; MOTP = the mean joint error (MPJPE, mm) of the matches.

Run ``fastervoxelpose track-eval`` (``--help`` for the options); docs/TRACKING.md has the table and the command that made it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from ..core.skeletons import get_skeleton, pose_root
from ..tracking.tracker import PoseTracker, TrackerConfig

__all__ = ["SequenceConfig", "DetectionNoise", "Detections", "MotSummary", "load_trajectories", "make_sequence",
           "detect", "clear_mot", "run_tracker", "evaluate", "RootTracker"]

DEFAULT_MOCAP = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "mocap_cmu"
SKELETON = "coco17"


@dataclass(frozen=True)
class SequenceConfig:
    """One synthetic sequence: ``people`` people over ``frames`` frames at ``fps``."""

    people: int = 4
    frames: int = 150
    fps: float = 30.0
    min_separation_mm: float = 500.0
    crossing_radius_mm: float = 1000.0     # paths pass within this of the centre
    size_range: tuple[float, float] = (0.85, 1.15)
    min_presence: float = 0.6              # each person is in at least this fraction of the frames


@dataclass(frozen=True)
class DetectionNoise:
    """Detector errors (all per person and frame unless noted)."""

    root_mm: float = 25.0                 # error shared by all joints of a detection (std per axis)
    joint_mm: float = 30.0                # further error per joint (std per axis)
    outlier_probability: float = 0.02     # per joint
    outlier_mm: float = 200.0
    miss_probability: float = 0.05        # long-run fraction of missed detections
    miss_burst: float = 3.0               # mean length of a run of misses, frames
    false_positives: float = 0.1          # Poisson mean of false positives per frame
    space_mm: tuple[float, float] = (8000.0, 8000.0)  # false positives appear uniformly in this area
    roots_from_joints: bool = False       # the root is the noisy pose's mid-hip (joint outliers move it)


@dataclass
class Detections:
    """One frame: ``poses`` ``(N, J, 3)``, ``roots`` ``(N, 3)``, ``scores`` ``(N,)`` and ``truth``
    ``(N,)`` the person each came from (-1: false positive)."""

    poses: np.ndarray
    roots: np.ndarray
    scores: np.ndarray
    truth: np.ndarray


@dataclass
class MotSummary:
    """CLEAR-MOT counts over one or more sequences."""

    ground_truth: int = 0
    misses: int = 0
    false_positives: int = 0
    id_switches: int = 0
    matches: int = 0
    error_sum_mm: float = 0.0
    sequences: int = 0
    sequences_with_switch: int = 0
    min_separation_mm: float = float("inf")

    @property
    def mota(self) -> float:
        return 1.0 - (self.misses + self.false_positives + self.id_switches) / max(self.ground_truth, 1)

    @property
    def motp_mm(self) -> float:
        return self.error_sum_mm / self.matches if self.matches else float("nan")

    def add(self, other: "MotSummary") -> None:
        self.ground_truth += other.ground_truth
        self.misses += other.misses
        self.false_positives += other.false_positives
        self.id_switches += other.id_switches
        self.matches += other.matches
        self.error_sum_mm += other.error_sum_mm
        self.sequences += other.sequences
        self.sequences_with_switch += other.sequences_with_switch
        self.min_separation_mm = min(self.min_separation_mm, other.min_separation_mm)


# --- sequences ------------------------------------------------------------------------------------
def load_trajectories(folder: str | Path = DEFAULT_MOCAP, stride: int = 4) -> dict[str, np.ndarray]:
    """Every BVH / ASF-AMC trial under ``folder`` -> ``{trial: (F, 17, 3)}`` COCO-17 joints in world
    mm (z up, **not** canonicalised: the real trajectory), every ``stride``-th frame (120 -> 30 fps)."""
    from ..datasets.mocap import landmarks_from_motion, read_amc, read_asf, read_bvh
    from ..datasets.mocap.landmarks import landmarks_to_skeleton

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"mocap: {folder} is not a folder (the CMU mocap of shared/data/mocap_cmu)")
    out: dict[str, np.ndarray] = {}
    for path in sorted(folder.rglob("*.bvh")):
        out[f"{path.stem}.bvh"] = landmarks_from_motion(read_bvh(path), slice(1, None, stride))
    for path in sorted(folder.rglob("*.amc")):
        asf = path.with_name(path.stem.split("_")[0] + ".asf")
        if asf.exists():
            out[f"{path.stem}.amc"] = landmarks_from_motion(read_amc(path, read_asf(asf)), slice(0, None, stride))
    if not out:
        raise ValueError(f"mocap: {folder} holds no .bvh or .amc trials")
    return {k: landmarks_to_skeleton(v, SKELETON) for k, v in out.items()}


def _pairwise_closest(gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(T, P, J, 3)`` (NaN = absent) -> closest x-y root distance per pair ``(P, P)`` (inf when
    never together) and the direction ``(P, P, 2)`` from a to b at that moment."""
    roots = pose_root(gt, get_skeleton(SKELETON))[..., :2]  # (T, P, 2)
    diff = roots[:, None, :, :] - roots[:, :, None, :]  # (T, a, b, 2): b - a
    dist = np.linalg.norm(diff, axis=-1)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    t = np.argmin(dist, axis=0)  # (P, P)
    P = gt.shape[1]
    a, b = np.meshgrid(np.arange(P), np.arange(P), indexing="ij")
    closest = dist[t, a, b]
    direction = diff[t, a, b] / np.maximum(closest[..., None], 1e-9)
    np.fill_diagonal(closest, np.inf)
    return closest, np.nan_to_num(direction)


def min_separation(gt: np.ndarray) -> float:
    """The closest x-y root distance (mm) of any two people present in the same frame."""
    return float(_pairwise_closest(gt)[0].min()) if gt.shape[1] > 1 else float("inf")


def make_sequence(trials: dict[str, np.ndarray], config: SequenceConfig, rng: np.random.Generator) -> np.ndarray:
    """Ground truth ``(T, P, 17, 3)`` world mm, NaN where a person is absent (module docstring)."""
    T, P = config.frames, config.people
    usable = [v for v in trials.values() if len(v) >= T]
    if not usable:
        raise ValueError(f"frames: no mocap trial has {T} frames (longest {max(len(v) for v in trials.values())})")
    for _ in range(50):  # a layout that cannot be separated to the target is redrawn
        gt = _layout(usable, config, rng)
        if P == 1 or _separate(gt, config.min_separation_mm):
            return gt
    raise RuntimeError(f"min_separation_mm: could not place {P} people {config.min_separation_mm:.0f} mm apart "
                       "in 50 layouts")


def _layout(usable: list[np.ndarray], config: SequenceConfig, rng: np.random.Generator) -> np.ndarray:
    T, P = config.frames, config.people
    sk = get_skeleton(SKELETON)
    gt = np.full((T, P, sk.num_joints, 3), np.nan)
    for p in range(P):
        trial = usable[int(rng.integers(len(usable)))]
        start = int(rng.integers(0, len(trial) - T + 1))
        clip = trial[start:start + T].copy()
        scale = rng.uniform(*config.size_range)
        root = pose_root(clip, sk)
        centre = np.nanmean(root[:, :2], axis=0)
        local = clip.copy()
        local[..., :2] -= centre
        local *= scale  # about the floor and the path's centre: bigger people, same floor
        a = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(a), np.sin(a)
        x, y = local[..., 0].copy(), local[..., 1].copy()
        local[..., 0], local[..., 1] = c * x - s * y, s * x + c * y
        r = config.crossing_radius_mm * np.sqrt(rng.random())
        phi = rng.uniform(-np.pi, np.pi)
        local[..., 0] += r * np.cos(phi)
        local[..., 1] += r * np.sin(phi)
        present = int(np.ceil(config.min_presence * T))
        length = int(rng.integers(present, T + 1))
        first = int(rng.integers(0, T - length + 1))
        gt[first:first + length, p] = local[first:first + length]
    return gt


def _separate(gt: np.ndarray, target: float, tol: float = 25.0, iterations: int = 200) -> bool:
    """Shifts whole trajectories (in place) until every pair stays >= ``target`` apart and the
    closest pair is within ``tol`` of it; False when that does not happen in ``iterations``."""
    for _ in range(iterations):
        closest, direction = _pairwise_closest(gt)
        P = gt.shape[1]
        shift = np.zeros((P, 2))
        violated = False
        for a in range(P):
            for b in range(a + 1, P):
                if closest[a, b] < target:
                    push = (target - closest[a, b]) / 2 + tol / 4
                    shift[a] -= push * direction[a, b]
                    shift[b] += push * direction[a, b]
                    violated = True
        if not violated:
            d = closest[np.isfinite(closest)]
            if not len(d) or d.min() <= target + tol:
                return True
            ai, bi = np.unravel_index(np.argmin(np.where(np.isfinite(closest), closest, np.inf)), closest.shape)
            a, b = int(ai), int(bi)
            pull = (closest[a, b] - target) / 2 - tol / 4
            shift[a] += pull * direction[a, b]
            shift[b] -= pull * direction[a, b]
        gt[..., :2] += shift[None, :, None, :]
    return False


# --- detections ---------------------------------------------------------------------------------
def detect(gt: np.ndarray, noise: DetectionNoise, rng: np.random.Generator,
           false_positive_poses: np.ndarray) -> list[Detections]:
    """Noisy detections of ``gt`` ``(T, P, J, 3)`` per frame (module docstring);
    ``false_positive_poses`` ``(N, J, 3)`` are real poses placed at random for the false positives."""
    T, P, J, _ = gt.shape
    sk = get_skeleton(SKELETON)
    stay = 1.0 - 1.0 / noise.miss_burst  # P(missed -> missed)
    p = noise.miss_probability
    start = p * (1.0 - stay) / max(1.0 - p, 1e-9)  # P(seen -> missed) giving the long-run rate p
    missed = np.asarray(rng.random(P) < p, dtype=bool)
    fp_local = false_positive_poses - np.concatenate(
        [pose_root(false_positive_poses, sk)[:, None, :2], np.zeros((len(false_positive_poses), 1, 1))], axis=-1)
    out = []
    for t in range(T):
        missed = np.asarray(np.where(missed, rng.random(P) < stay, rng.random(P) < start), dtype=bool)
        poses, roots, truth = [], [], []
        for q in range(P):
            if not np.isfinite(gt[t, q]).all() or missed[q]:
                continue
            root_error = rng.normal(0, noise.root_mm, 3)
            pose = gt[t, q] + root_error + rng.normal(0, noise.joint_mm, (J, 3))
            outlier = np.asarray(rng.random(J) < noise.outlier_probability, dtype=bool)
            pose[outlier] += rng.normal(0, noise.outlier_mm, (int(outlier.sum()), 3))
            poses.append(pose)
            roots.append(pose_root(pose, sk) if noise.roots_from_joints else pose_root(gt[t, q], sk) + root_error)
            truth.append(q)
        for _ in range(int(rng.poisson(noise.false_positives))):
            pose = fp_local[int(rng.integers(len(fp_local)))] * rng.uniform(0.85, 1.15)
            a = rng.uniform(-np.pi, np.pi)
            c, s = np.cos(a), np.sin(a)
            x, y = pose[:, 0].copy(), pose[:, 1].copy()
            pose[:, 0] = c * x - s * y + rng.uniform(-noise.space_mm[0] / 2, noise.space_mm[0] / 2)
            pose[:, 1] = s * x + c * y + rng.uniform(-noise.space_mm[1] / 2, noise.space_mm[1] / 2)
            poses.append(pose)
            roots.append(pose_root(pose, sk))
            truth.append(-1)
        arr = np.stack(poses) if poses else np.zeros((0, J, 3))
        roots_a = np.stack(roots) if roots else np.zeros((0, 3))
        truth_a = np.array(truth, dtype=np.int64)
        scores = np.where(truth_a >= 0, rng.uniform(0.5, 1.0, len(truth_a)), rng.uniform(0.2, 0.7, len(truth_a)))
        order = rng.permutation(len(arr))  # detectors give no order
        out.append(Detections(arr[order], roots_a[order], scores[order], truth_a[order]))
    return out


# --- scoring --------------------------------------------------------------------------------------
def clear_mot(gt: np.ndarray, hypotheses: Sequence[tuple[Sequence[int | None], np.ndarray]],
              threshold_mm: float = 500.0) -> MotSummary:
    """CLEAR-MOT counts of ``hypotheses`` (per frame: ids (None = not reported) and poses
    ``(N, J, 3)``) against ``gt`` ``(T, P, J, 3)`` (NaN = absent); matching on root distance."""
    T, P = gt.shape[:2]
    if len(hypotheses) != T:
        raise ValueError(f"hypotheses: expected one entry per frame ({T}), got {len(hypotheses)}")
    sk = get_skeleton(SKELETON)
    gt_roots = pose_root(gt, sk)
    summary = MotSummary(sequences=1, min_separation_mm=min_separation(gt))
    last: dict[int, int] = {}  # ground-truth person -> id at its last match
    for t in range(T):
        ids_in, poses = hypotheses[t]
        keep = [k for k, i in enumerate(ids_in) if i is not None]
        ids = [int(ids_in[k]) for k in keep]  # type: ignore[arg-type]
        hp = np.asarray(poses, dtype=np.float64)[keep] if keep else np.zeros((0,) + gt.shape[2:])
        h_roots = pose_root(hp, sk)
        present = [q for q in range(P) if np.isfinite(gt[t, q]).all()]
        summary.ground_truth += len(present)
        dist = np.linalg.norm(gt_roots[t, present][:, None] - h_roots[None], axis=-1) if present and len(ids) else \
            np.zeros((len(present), len(ids)))
        pairs: dict[int, int] = {}  # row -> column
        for r, q in enumerate(present):  # keep valid correspondences
            if q in last and last[q] in ids:
                c = ids.index(last[q])
                if dist[r, c] <= threshold_mm and c not in pairs.values():
                    pairs[r] = c
        rows = [r for r in range(len(present)) if r not in pairs]
        cols = [c for c in range(len(ids)) if c not in pairs.values()]
        if rows and cols:
            sub = dist[np.ix_(rows, cols)]
            big = np.where(sub <= threshold_mm, sub, 1e9)
            for i, j in zip(*linear_sum_assignment(big)):
                if big[i, j] < 1e9:
                    pairs[rows[i]] = cols[j]
        for r, c in pairs.items():
            q = present[r]
            if q in last and last[q] != ids[c]:
                summary.id_switches += 1
            last[q] = ids[c]
            summary.matches += 1
            summary.error_sum_mm += float(np.nanmean(np.linalg.norm(hp[c] - gt[t, q], axis=-1)))
        summary.misses += len(present) - len(pairs)
        summary.false_positives += len(ids) - len(pairs)
    summary.sequences_with_switch = int(summary.id_switches > 0)
    return summary


#: One tracker run: (a frame's detections, its number) -> one id per detection.
Tracker = Callable[[Detections, int], "list[int | None]"]


def pose_tracker(config: TrackerConfig | None = None) -> Callable[[], Tracker]:
    """A factory of :class:`PoseTracker` runs (one fresh tracker per sequence)."""
    def make() -> Tracker:
        tracker = PoseTracker(SKELETON, config)
        return lambda d, frame: tracker.update(d.poses, d.roots, d.scores, frame=frame)
    return make


def greedy_root_tracker(radius_mm: float = 500.0) -> Callable[[], Tracker]:
    """The previous greedy nearest-root tracker (:class:`RootTracker`), the study's baseline."""

    def make() -> Tracker:
        tracker = RootTracker(radius_mm)

        def step(d: Detections, frame: int) -> list[int | None]:
            return list(tracker.assign(d.roots))
        return step
    return make


def run_tracker(make: Callable[[], Tracker], frames: Sequence[Detections]) -> list[tuple[list[int | None], np.ndarray]]:
    tracker = make()
    return [(tracker(d, t), d.poses) for t, d in enumerate(frames)]


@dataclass
class StudyResult:
    separation_mm: float
    trackers: dict[str, MotSummary] = field(default_factory=dict)


def evaluate(separations_mm: Sequence[float], trackers: dict[str, Callable[[], Tracker]], sequences: int = 20,
             config: SequenceConfig = SequenceConfig(), noise: DetectionNoise = DetectionNoise(), seed: int = 0,
             trials: dict[str, np.ndarray] | None = None, threshold_mm: float = 500.0) -> list[StudyResult]:
    """For each separation, ``sequences`` seeded sequences scored for each tracker."""
    if trials is None:
        trials = load_trajectories()
    pool = np.concatenate([v[::10] for v in trials.values()])
    results = []
    for s_index, sep in enumerate(separations_mm):
        result = StudyResult(float(sep), {name: MotSummary(sequences=0) for name in trackers})
        for k in range(sequences):
            rng = np.random.default_rng([seed, s_index, k])
            gt = make_sequence(trials, SequenceConfig(**{**config.__dict__, "min_separation_mm": float(sep)}), rng)
            frames = detect(gt, noise, rng, pool)
            for name, make in trackers.items():
                result.trackers[name].add(clear_mot(gt, run_tracker(make, frames), threshold_mm))
        results.append(result)
    return results


def table(results: Sequence[StudyResult]) -> str:
    """A markdown table: one row per separation and tracker."""
    lines = ["| min separation | tracker | closest seen mm | GT | misses | FP | id switches | seqs with switch "
             "| MOTA | MOTP mm |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        for name, m in r.trackers.items():
            lines.append(f"| {r.separation_mm / 1000:.2f} m | {name} | {m.min_separation_mm:.0f} | {m.ground_truth} | "
                         f"{m.misses} | {m.false_positives} | {m.id_switches} | {m.sequences_with_switch}/{m.sequences}"
                         f" | {m.mota:.3f} | {m.motp_mm:.1f} |")
    return "\n".join(lines)


class RootTracker:
    """Greedy nearest-root identities across frames: a person keeps the id of the closest root of
    the previous frame within ``radius_mm``; others get new ids. The baseline of
    this study; inference uses :class:`~fastervoxelpose.tracking.tracker.PoseTracker`."""

    def __init__(self, radius_mm: float = 500.0):
        self.radius_mm = radius_mm
        self._last: dict[int, np.ndarray] = {}
        self._next = 0

    def assign(self, roots: np.ndarray) -> list[int]:
        ids: list[int | None] = [None] * len(roots)
        pairs = sorted(((float(np.linalg.norm(r[:2] - prev[:2])), i, pid)
                        for i, r in enumerate(roots) for pid, prev in self._last.items()))
        used: set[int] = set()
        for d, i, pid in pairs:
            if d > self.radius_mm:
                break
            if ids[i] is None and pid not in used:
                ids[i] = pid
                used.add(pid)
        for i in range(len(ids)):
            if ids[i] is None:
                ids[i] = self._next
                self._next += 1
        self._last = {pid: roots[i] for i, pid in enumerate(ids) if pid is not None}
        return [int(i) for i in ids if i is not None]
