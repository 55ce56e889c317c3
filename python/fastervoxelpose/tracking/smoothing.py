"""Temporal smoothing of 3D joints, per track id.

* Offline, :func:`butterworth`: a zero-phase low-pass Butterworth filter (``scipy.signal.filtfilt``)
  over each joint coordinate of a :class:`~fastervoxelpose.tracking.trajectories.Trajectory`, as Pose2Sim
  filters its TRC (its default: order 4, 6 Hz cut-off; ``filtfilt`` of an order-2 design, which
  doubles the order, exactly as Pose2Sim does).
* Online, :class:`OneEuroFilter` (Casiez et al., CHI 2012) and :class:`OnlineSmoother`, which
  keeps one filter per track id for :class:`~fastervoxelpose.runtime.pipeline.Pipeline` and ``infer``'s
  stream: each frame is smoothed as it arrives, from the past only.

Gaps: a joint missing for at most ``max_gap`` frames inside a track is bridged (offline: linear
interpolation, then filtered with its neighbours; the bridged frames get confidence 0; online: the
filter carries on across the gap, its time step the gap's length). A longer gap splits the track:
each side is filtered on its own (the online filter restarts), and the missing frames stay missing.
Nothing is extrapolated past the ends of a track.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .trajectories import Trajectory

__all__ = ["ButterworthConfig", "butterworth", "smooth_trajectories", "OneEuroConfig", "OneEuroFilter",
           "OnlineSmoother", "segments"]


@dataclass(frozen=True)
class ButterworthConfig:
    """The offline filter.

    Attributes:
        cutoff_hz: low-pass cut-off, below half the frame rate.
        order: the zero-phase order, even (``filtfilt`` of an ``order / 2`` design, as Pose2Sim).
        max_gap: longest run of missing frames that is bridged; longer gaps split the track.
    """

    cutoff_hz: float = 6.0
    order: int = 4
    max_gap: int = 10

    def __post_init__(self) -> None:
        if not self.cutoff_hz > 0:
            raise ValueError(f"cutoff_hz: expected > 0, got {self.cutoff_hz}")
        if self.order < 2 or self.order % 2:
            raise ValueError(f"order: expected an even number >= 2 (filtfilt doubles the design's order), got "
                             f"{self.order}")
        if self.max_gap < 0:
            raise ValueError(f"max_gap: expected >= 0, got {self.max_gap}")


def segments(present: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """``[start, end)`` index ranges of ``present`` (a ``(T,)`` bool) that begin and end on a present
    sample, with no run of more than ``max_gap`` missing samples inside."""
    idx = np.flatnonzero(present)
    if not len(idx):
        return []
    breaks = np.flatnonzero(np.diff(idx) > max_gap + 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]]) + 1
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


def _zero_phase(x: np.ndarray, b: np.ndarray, a: np.ndarray) -> np.ndarray:
    from scipy.signal import filtfilt

    padlen = 3 * max(len(a), len(b))
    if len(x) <= padlen:  # too short for the filter's edge handling: left as measured
        return x
    return filtfilt(b, a, x, axis=0, padlen=padlen)


def butterworth(trajectory: Trajectory, fps: float, config: ButterworthConfig | None = None) -> Trajectory:
    """The zero-phase low-pass filtered ``trajectory`` (see the module docstring for gaps).

    Args:
        trajectory: one track.
        fps: its frame rate.
        config: cut-off, order and the longest bridged gap (default: Pose2Sim's order 4, 6 Hz).

    Returns:
        A trajectory of the same frames: filtered where a joint is present or bridged, NaN
        elsewhere; bridged samples have confidence 0. Segments of 3 x (order / 2 + 1) samples
        or fewer are too short for the filter's edge padding and stay as they are.

    Raises:
        ValueError: ``fps`` not above twice the cut-off.
    """
    from scipy.signal import butter

    config = config or ButterworthConfig()
    if not fps > 2 * config.cutoff_hz:
        raise ValueError(f"fps: the cut-off {config.cutoff_hz} Hz must be below half the frame rate, got fps {fps}")
    b, a = butter(config.order // 2, config.cutoff_hz / (fps / 2), btype="low")
    joints = np.full_like(trajectory.joints, np.nan)
    confidence = trajectory.confidence.copy()
    present = trajectory.present
    for j in range(trajectory.num_joints):
        for start, end in segments(present[:, j], config.max_gap):
            t = np.arange(start, end)
            ok = present[start:end, j]
            x = trajectory.joints[start:end, j]
            filled = np.stack([np.interp(t, t[ok], x[ok, d]) for d in range(3)], axis=-1)
            joints[start:end, j] = _zero_phase(filled, b, a)
            confidence[start:end, j] = np.where(ok, confidence[start:end, j], 0.0)
    return trajectory.with_joints(joints, confidence)


def smooth_trajectories(trajectories: Sequence[Trajectory], fps: float,
                        config: ButterworthConfig | None = None) -> list[Trajectory]:
    """:func:`butterworth` of each trajectory."""
    return [butterworth(t, fps, config) for t in trajectories]


@dataclass(frozen=True)
class OneEuroConfig:
    """The online filter (Casiez et al. 2012), positions in mm and speeds in mm/s.

    Attributes:
        min_cutoff_hz: cut-off at rest (lower: less jitter when still, more lag).
        beta: cut-off increase per mm/s of speed (higher: less lag in fast motion).
        derivative_cutoff_hz: cut-off of the speed estimate.
        max_gap: a joint missing longer than this many frames restarts its filter.
    """

    min_cutoff_hz: float = 1.0
    beta: float = 0.005
    derivative_cutoff_hz: float = 1.0
    max_gap: int = 10

    def __post_init__(self) -> None:
        if not (self.min_cutoff_hz > 0 and self.derivative_cutoff_hz > 0 and self.beta >= 0):
            raise ValueError(f"OneEuroConfig: expected min_cutoff_hz > 0, derivative_cutoff_hz > 0, beta >= 0, got "
                             f"{self.min_cutoff_hz}, {self.derivative_cutoff_hz}, {self.beta}")
        if self.max_gap < 0:
            raise ValueError(f"max_gap: expected >= 0, got {self.max_gap}")


def _alpha(cutoff_hz: np.ndarray | float, dt: float) -> np.ndarray:
    tau = 1.0 / (2 * np.pi * np.asarray(cutoff_hz))
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter:
    """A One-Euro filter over ``(J, 3)`` points, one state per joint: a joint that is NaN in a
    frame gives NaN and keeps its state; after more than ``max_gap`` frames missing it restarts."""

    def __init__(self, fps: float, config: OneEuroConfig | None = None):
        if not fps > 0:
            raise ValueError(f"fps: expected > 0, got {fps}")
        self.fps = float(fps)
        self.config = config or OneEuroConfig()
        self._x: np.ndarray | None = None      # (J, 3) filtered positions
        self._dx: np.ndarray | None = None     # (J, 3) filtered speeds, mm/s
        self._seen: np.ndarray | None = None   # (J,) frame of each joint's last update

    def __call__(self, frame: int, points: np.ndarray) -> np.ndarray:
        """The filtered ``points`` ``(J, 3)`` of ``frame`` (frames must increase)."""
        points = np.asarray(points, dtype=np.float64)
        if self._x is None or self._x.shape != points.shape:
            self._x = np.full(points.shape, np.nan)
            self._dx = np.zeros(points.shape)
            self._seen = np.full(points.shape[0], -(10 ** 12), dtype=np.int64)
        assert self._dx is not None and self._seen is not None
        ok = np.all(np.isfinite(points), axis=-1)
        gap = frame - self._seen
        if np.any(ok & (gap <= 0)):
            raise ValueError(f"frame: expected increasing frame numbers, got {frame} after {int(self._seen.max())}")
        restart = ok & ((gap > self.config.max_gap + 1) | ~np.all(np.isfinite(self._x), axis=-1))
        update = ok & ~restart
        self._x[restart] = points[restart]
        self._dx[restart] = 0.0
        if np.any(update):
            dt = gap[update][:, None] / self.fps
            x_prev, dx_prev = self._x[update], self._dx[update]
            dx = (points[update] - x_prev) / dt
            a_d = _alpha(self.config.derivative_cutoff_hz, dt)
            dx_hat = a_d * dx + (1 - a_d) * dx_prev
            speed = np.linalg.norm(dx_hat, axis=-1, keepdims=True)
            a = _alpha(self.config.min_cutoff_hz + self.config.beta * speed, dt)
            self._x[update] = a * points[update] + (1 - a) * x_prev
            self._dx[update] = dx_hat
        self._seen[ok] = frame
        return np.where(ok[:, None], self._x, np.nan)


@dataclass
class OnlineSmoother:
    """One :class:`OneEuroFilter` per track id, for a stream of per-frame people.

    People without an id pass through unchanged. A track not seen for more than
    ``config.max_gap`` frames is forgotten (a later person with its id starts afresh).
    """

    fps: float
    config: OneEuroConfig = field(default_factory=OneEuroConfig)
    _filters: dict[int, tuple[OneEuroFilter, int]] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.fps > 0:
            raise ValueError(f"fps: expected > 0, got {self.fps}")

    def smooth(self, frame: int, people: Sequence[Any]) -> list[Any]:
        """``people`` of ``frame`` (dataclasses with ``id`` and ``joints``, e.g.
        :class:`~fastervoxelpose.runtime.inference.Person`) with their joints smoothed; returns new objects
        (``dataclasses.replace``), the inputs are not changed."""
        from dataclasses import replace

        out = []
        for person in people:
            if person.id is None:
                out.append(person)
                continue
            filt, _ = self._filters.get(person.id, (None, 0))
            if filt is None:
                filt = OneEuroFilter(self.fps, self.config)
            self._filters[person.id] = (filt, frame)
            out.append(replace(person, joints=filt(frame, person.joints)))
        stale = [k for k, (_, seen) in self._filters.items() if frame - seen > self.config.max_gap + 1]
        for k in stale:
            del self._filters[k]
        return out

    def reset(self) -> None:
        """Forgets every track (a new sequence)."""
        self._filters.clear()
