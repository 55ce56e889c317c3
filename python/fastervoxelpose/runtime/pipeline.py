"""Streaming inference: a warm model, frames as they arrive, geometry overlapped with the CNNs.

:class:`Pipeline` is built once from a model and a rig: it puts the model in eval mode, builds the
rig's sampling tables (one warm-up frame) and keeps both for every later frame. Then

* :meth:`Pipeline.process` runs one frame now and returns its :class:`PipelineResult`;
* :meth:`Pipeline.run` takes an iterable of frames (a list, a generator reading files, a
  :class:`FrameFeed` that a camera callback pushes into) and yields the results in order.

In :meth:`Pipeline.run` a worker thread takes each frame from the source as it arrives and runs the
first geometry stage (:meth:`fastervoxelpose.models.FasterVoxelPose.prepare`: the bird's-eye map,
in the Rust core, which releases the GIL) while the calling thread runs the networks and the
remaining geometry of the previous frame; a bounded queue (``queue_size`` prepared frames) keeps
memory bounded and applies back-pressure to the source. Results are exactly those of
``model(heatmaps, rig)`` frame by frame.

Each result carries its latency (the frame's arrival, when the source handed it over, to the
result) and stage times; :attr:`Pipeline.stats` summarises the last run (frames/s, latency
percentiles). An exception in the source, the geometry or the networks stops the run and reaches
the caller as the original exception, with a note naming the frame (``exc.__notes__``).
:meth:`Pipeline.close` (or the ``with`` block) stops the worker.

``fastervoxelpose bench pipeline`` (:mod:`fastervoxelpose.bench.pipeline`) measures serial vs
pipelined frames/s on a shipped model (docs/TRACKING.md).
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Iterator

import numpy as np
import torch

from ..core.cameras import CameraRig
from ..io.results import FrameResult, Person
from ..io.sources import FrameInput
from ..models import FasterVoxelPose
from ..models.faster_voxelpose import PreparedInput
from ..refine import Evidence, RefineConfig, Refiner, check_mode, frame_evidence
from ..tracking.smoothing import OnlineSmoother
from ..tracking.tracker import PoseTracker, TrackerConfig, model_skeleton
from .loading import InferenceModel
from .onnx import OnnxModel

__all__ = ["Pipeline", "PipelineResult", "FrameFeed", "run_inference", "InferenceStats",
           "STREAM_TRACKING", "output_array", "frame_evidence_of", "frame_people", "untracked_people",
           "track_people"]


#: The tracker settings of inference and :class:`~fastervoxelpose.runtime.pipeline.Pipeline`: the tracker's
#: defaults (``min_hits=3``: one-off false positives take no ids, a track's first two frames have
#: ``null`` ids; ``min_hits=1`` gives ids at once but more id switches, docs/TRACKING.md).
STREAM_TRACKING = TrackerConfig()


@dataclass
class InferenceStats:
    """The numbers of a run of frames: what :func:`run_inference` returns, ``fastervoxelpose
    infer`` prints (:meth:`text`) and :attr:`Pipeline.stats` holds (updated as each result comes).

    Attributes:
        frames, people: results given and the people in them.
        input_s: waiting for the source's frames (reading files, rendering heatmaps).
        total_s: the first frame asked for to the end of the run (or to the latest result while
            it runs).
        refine_s: the verification and refinement, the tracker and the smoother, summed.
        latencies_s: per frame, its arrival (when the source handed it over) to its result.
        prepare_s, network_s: per frame, the model's two stages: the first geometry stage, and the
            networks with the rest of the geometry (:class:`~fastervoxelpose.io.results.FrameResult`).
    """

    frames: int = 0
    people: int = 0
    input_s: float = 0.0
    total_s: float = 0.0
    refine_s: float = 0.0
    latencies_s: list[float] = field(default_factory=list)
    prepare_s: list[float] = field(default_factory=list)
    network_s: list[float] = field(default_factory=list)

    def add(self, result: FrameResult) -> None:
        """Counts one frame's result."""
        self.frames += 1
        self.people += len(result.people)
        self.refine_s += result.refine_s
        self.latencies_s.append(result.latency_s)
        self.prepare_s.append(result.prepare_s)
        self.network_s.append(result.network_s)

    @property
    def model_s(self) -> float:
        """The model's forward, summed over the frames (both stages)."""
        return float(sum(self.prepare_s) + sum(self.network_s))

    @property
    def fps(self) -> float:
        return self.frames / self.total_s if self.total_s > 0 else float("nan")

    def latency_ms(self, percentile: float) -> float:
        """A percentile (0-100) of the frames' latencies, ms (NaN before the first frame)."""
        return float(np.percentile(self.latencies_s, percentile) * 1e3) if self.latencies_s else float("nan")

    def text(self) -> str:
        """One line: frames, people, time, frames/s, the per-frame input, model and refine and
        track times, and the latency median, p95 and max."""
        n = max(self.frames, 1)
        line = (f"{self.frames} frames, {self.people} people in {self.total_s:.2f} s: {self.fps:.1f} frames/s "
                f"(input {1e3 * self.input_s / n:.1f} ms/frame, model {1e3 * self.model_s / n:.1f} ms/frame, "
                f"refine and track {1e3 * self.refine_s / n:.1f} ms/frame)")
        if self.frames:
            line += (f"; latency median {self.latency_ms(50):.0f} ms, p95 {self.latency_ms(95):.0f} ms, "
                     f"max {self.latency_ms(100):.0f} ms")
        return line


def output_array(x: Any) -> np.ndarray:
    """A field of a model output as numpy: a torch tensor (any device; half precision as float32)
    of :class:`~fastervoxelpose.models.PoseOutput`, or an array of :class:`~fastervoxelpose.runtime.onnx.OnnxOutput`."""
    if isinstance(x, np.ndarray):
        return x
    t = x.detach().cpu()
    return (t.float() if t.is_floating_point() else t).numpy()


def frame_evidence_of(model: InferenceModel, item: Any) -> Evidence | None:
    """The 2D evidence of a frame for the refinement: a :class:`FrameInput`'s detections (keypoint
    sources), else its heatmaps (or ``item`` itself: heatmaps ``(V, H, W, J)`` or ``(V, J, H, W)``)
    in the model's heatmap geometry; None for anything else."""
    detections, source = (item.detections, item.source_skeleton) if isinstance(item, FrameInput) else (None, None)
    heatmaps = item.heatmaps if isinstance(item, FrameInput) else item
    J = model.config.num_joints
    if isinstance(heatmaps, torch.Tensor):
        heatmaps = heatmaps.detach().cpu().numpy()
    if isinstance(heatmaps, np.ndarray) and heatmaps.ndim == 4 and J in (heatmaps.shape[1], heatmaps.shape[-1]):
        heatmaps = heatmaps if heatmaps.shape[-1] == J else np.moveaxis(heatmaps, 1, -1)
    else:
        heatmaps = None
    return frame_evidence(model.config.skeleton, model.config.heatmap_geometry, heatmaps, detections, source)


def gated_model_output(model: InferenceModel, heatmaps: Any, rig: CameraRig, refiner: Refiner | None,
                       evidence: Evidence | None, refine: str = "full", keep_planes: bool = False) -> Any:
    """The model's output for one frame (``heatmaps``: its input, or its prepared input), with
    the refiner's proposal gate (:meth:`~fastervoxelpose.refine.Refiner.proposal_gate`) before
    the joint network, which then skips the proposals the refinement would drop as ghosts."""
    with torch.no_grad():
        gate = refiner.proposal_gate(evidence, refine) if refiner is not None else None
        return model(heatmaps, rig, proposal_gates=[gate], keep_planes=keep_planes)


def untracked_people(model: InferenceModel, out: Any, refiner: Refiner | None = None, evidence: Evidence | None = None,
                     refine: str = "full") -> tuple[list[Person], np.ndarray]:
    """The valid people of a batch-of-one output, best first, without ids, and their proposal
    roots ``(P, 3)`` (what a tracker matches on); with a ``refiner`` and the frame's ``evidence``,
    verified and refined first (``refine``: ``"full"``, ``"verify"`` or ``"none"``,
    :mod:`fastervoxelpose.refine`)."""
    valid = output_array(out.valid[0])
    scores = output_array(out.scores[0])
    poses = output_array(out.poses[0])
    roots = output_array(out.roots[0])
    keep = [k for k in np.argsort(-scores) if valid[k]]
    confidence: list[np.ndarray | None] = [None] * len(keep)
    if refiner is not None and evidence is not None and refine != "none" and keep:
        # no roots: the model already ran the refiner's proposal gate (gated_model_output)
        result = refiner(poses[keep], scores[keep], evidence, refine)
        by_score = sorted(range(len(result)), key=lambda i: -float(result.scores[i]))  # people sorted by score
        keep = [keep[int(result.index[i])] for i in by_score]
        poses = poses.copy()
        poses[keep] = result.poses[by_score]
        confidence = [np.stack([result.views[i], result.residual_px[i]], axis=1) if result.refined else None
                      for i in by_score]
    people = [Person(None, float(scores[k]), model.config.skeleton, poses[k], confidence[i])
              for i, k in enumerate(keep)]
    return people, roots[keep].reshape(len(keep), 3)


def track_people(tracker: PoseTracker, people: list[Person], roots: np.ndarray, num_joints: int,
                 frame: int | None = None) -> list[Person]:
    """``people`` (of :func:`untracked_people`) with the ids that ``tracker`` gives them in this frame."""
    poses = np.stack([p.joints for p in people]) if people else np.zeros((0, num_joints, 3))
    scores = np.array([p.score for p in people], dtype=np.float64)
    ids = tracker.update(poses.reshape(len(people), num_joints, 3), roots, scores, frame=frame)
    return [replace(p, id=i) for p, i in zip(people, ids)]


def frame_people(model: InferenceModel, out: Any, tracker: PoseTracker | None,
                 frame: int | None = None, refiner: Refiner | None = None, evidence: Evidence | None = None,
                 refine: str = "full") -> list[Person]:
    """:func:`untracked_people`, with the ids of ``tracker`` when it is a :class:`PoseTracker`."""
    people, roots = untracked_people(model, out, refiner, evidence, refine)
    if isinstance(tracker, PoseTracker):
        people = track_people(tracker, people, roots, model.config.num_joints, frame)
    return people


#: The result of one frame (:class:`~fastervoxelpose.io.results.FrameResult`, under its older name).
PipelineResult = FrameResult


#: The run statistics under their older name (:class:`InferenceStats`; one type for both).
PipelineStats = InferenceStats


class FrameFeed:
    """A thread-safe frame source for push-style producers (a camera callback): ``put`` frames,
    ``close`` at the end, and give the feed to :meth:`Pipeline.run`, which takes each frame as it
    arrives. ``put`` blocks while ``maxsize`` frames wait (back-pressure)."""

    _END = object()

    def __init__(self, maxsize: int = 8):
        if not isinstance(maxsize, int) or maxsize < 1:
            raise ValueError(f"maxsize: expected an integer >= 1, got {maxsize!r}")
        self._queue: queue.Queue[Any] = queue.Queue(maxsize)
        self._closed = False

    def put(self, frame: Any, timeout: float | None = None) -> None:
        if self._closed:
            raise ValueError("FrameFeed.put: the feed is closed")
        self._queue.put(frame, timeout=timeout)

    def close(self) -> None:
        """No more frames: the run ends after the frames already put."""
        if not self._closed:
            self._closed = True
            self._queue.put(self._END)

    def __iter__(self) -> Iterator[Any]:
        while True:
            item = self._queue.get()
            if item is self._END:
                return
            yield item


@dataclass
class _Prepared:
    index: int
    frame: int
    prepared: PreparedInput
    arrival_s: float
    prepare_s: float
    evidence: Evidence | None = None


@dataclass
class _Failure:
    index: int
    frame: int | None
    stage: str
    error: BaseException


_END = object()


@dataclass
class _Run:
    """State shared by one run's worker and consumer."""

    source: "_Timed"  # the frames, timing the waits for them
    out: "queue.Queue[Any]"
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None


class Pipeline:
    """Streaming 3D pose estimation with a warm model (see the module docstring).

    Args:
        model: a :class:`FasterVoxelPose` (put in eval mode; its device is kept), or an
            :class:`~fastervoxelpose.runtime.onnx.OnnxModel` (whose geometry runs with its networks).
        rig: the cameras of every frame.
        track: give people ids with a :class:`~fastervoxelpose.tracking.tracker.PoseTracker`.
        tracker_config: the tracker's :class:`~fastervoxelpose.tracking.tracker.TrackerConfig` (default
            :data:`fastervoxelpose.runtime.inference.STREAM_TRACKING`: ids from a person's third frame).
        overlap: :meth:`run` prepares the next frame in a worker thread (False: all in the caller's
            thread, frame by frame, for comparison).
        queue_size: prepared frames that may wait for the networks (memory bound).
        warm_up: run one empty frame at construction (builds the sampling tables).
        stop_timeout_s: how long stopping a run waits for a worker blocked in the source.
        smoother: an :class:`~fastervoxelpose.tracking.smoothing.OnlineSmoother` (One-Euro per track id)
            applied to each frame's tracked people as it comes out (None: raw joints).
        refine: verify and refine the poses with each frame's 2D evidence (``"full"``, the
            default; ``"verify"``; ``"none"``: the network's poses alone), :mod:`fastervoxelpose.refine`.
        refine_config: the refinement's :class:`~fastervoxelpose.refine.RefineConfig`.
        keep_planes: each result's ``output`` also holds the person planes the joint network saw
            (``person_planes``, for :func:`fastervoxelpose.video.pictures.frame_pictures`).
    """

    def __init__(self, model: FasterVoxelPose | OnnxModel, rig: CameraRig, *, track: bool = True,
                 tracker_config: TrackerConfig | None = None, overlap: bool = True, queue_size: int = 2,
                 warm_up: bool = True, stop_timeout_s: float = 5.0, smoother: OnlineSmoother | None = None,
                 refine: str = "full", refine_config: RefineConfig | None = None, keep_planes: bool = False):
        if not isinstance(model, (FasterVoxelPose, OnnxModel)):
            raise ValueError(f"model: expected a FasterVoxelPose or an OnnxModel, got {type(model).__name__}")
        if not isinstance(rig, CameraRig):
            raise ValueError(f"rig: expected a CameraRig, got {type(rig).__name__}")
        if not isinstance(queue_size, int) or isinstance(queue_size, bool) or queue_size < 1:
            raise ValueError(f"queue_size: expected an integer >= 1, got {queue_size!r}")
        self.model = model.eval() if isinstance(model, FasterVoxelPose) else model
        self.rig = rig
        self.overlap = bool(overlap)
        self.keep_planes = bool(keep_planes)
        self.queue_size = queue_size
        self.stop_timeout_s = float(stop_timeout_s)
        self.tracker = PoseTracker(model_skeleton(model.config.skeleton, model.config.num_joints),
                                   tracker_config or STREAM_TRACKING) if track else None
        self.smoother = smoother
        self.refine = check_mode(refine)
        self.refiner = (Refiner(rig, model.config.skeleton, refine_config, model.config.root_joints)
                        if refine != "none" else None)
        self.stats = InferenceStats()
        self._run: _Run | None = None
        self._closed = False
        self._lock = threading.Lock()
        if warm_up:
            w, h = model.config.heatmap_geometry.heatmap_size
            with torch.no_grad():
                self.model(np.zeros((1, len(rig), model.config.num_joints, h, w), np.float32), rig)

    # --- one frame ------------------------------------------------------------------------------
    def process(self, frame: Any, index: int = 0) -> PipelineResult:
        """Runs one frame (a :class:`~fastervoxelpose.runtime.inference.FrameInput`, or heatmaps ``(V, J, H,
        W)`` / ``(V, H, W, J)``, numpy or torch) now, in this thread."""
        self._check_open()
        if self._run is not None:
            raise RuntimeError("Pipeline.process: a run of this pipeline is in progress (its tracker is in use)")
        arrival = time.perf_counter()
        if isinstance(frame, FrameInput):
            frame = frame.rendered()
        number = self._frame_number(frame, index)
        prepared = self._prepare(frame)
        t1 = time.perf_counter()
        return self._finish(_Prepared(index, number, prepared, arrival, t1 - arrival, self._evidence(frame)))

    def reset(self) -> None:
        """Forgets the tracks (a new sequence); the tables and the model stay warm."""
        if self.tracker is not None:
            self.tracker.reset()
        if self.smoother is not None:
            self.smoother.reset()

    # --- a stream ---------------------------------------------------------------------------------
    def run(self, frames: Iterable[Any], callback: Callable[[PipelineResult], None] | None = None
            ) -> Iterator[PipelineResult]:
        """Yields the results of ``frames`` in order (and hands each to ``callback`` first). The
        frames are taken from ``frames`` as they arrive; see the module docstring. Consume the
        iterator (``for result in pipeline.run(...)``); leaving it early stops the worker."""
        self._check_open()
        with self._lock:
            if self._run is not None:
                raise RuntimeError("Pipeline.run: another run of this pipeline is in progress")
            state = _Run(_Timed(frames), queue.Queue(self.queue_size))
            self._run = state
        return self._consume(state, callback)

    def _consume(self, state: _Run, callback: Callable[[PipelineResult], None] | None) -> Iterator[PipelineResult]:
        stats = self.stats = InferenceStats()
        start = time.perf_counter()
        try:
            if self.overlap:
                state.thread = threading.Thread(target=self._worker, args=(state,), name="fastervoxelpose-pipeline",
                                                daemon=True)
                state.thread.start()
                items: Iterator[Any] = self._queued(state)
            else:
                items = self._inline(state)
            for item in items:
                if isinstance(item, _Failure):
                    _raise(item)
                try:
                    result = self._finish(item)
                except Exception as exc:
                    _raise(_Failure(item.index, item.frame, "networks", exc))
                stats.add(result)
                stats.input_s, stats.total_s = state.source.seconds, time.perf_counter() - start
                if callback is not None:
                    callback(result)
                yield result
        finally:
            self._stop(state)
            stats.input_s, stats.total_s = state.source.seconds, time.perf_counter() - start

    def _queued(self, state: _Run) -> Iterator[Any]:
        while True:
            item = state.out.get()
            if item is _END:
                return
            yield item
            if isinstance(item, _Failure):
                return

    def _inline(self, state: _Run) -> Iterator[Any]:
        index = 0
        while True:
            item = self._take(state, index)
            if item is _END:
                return
            yield item
            if isinstance(item, _Failure):
                return
            index += 1

    def _take(self, state: _Run, index: int) -> Any:
        """The next frame of the source, prepared: a :class:`_Prepared`, a :class:`_Failure` or _END."""
        try:
            frame = state.source.next_rendered()
        except StopIteration:
            return _END
        except Exception as exc:
            return _Failure(index, None, "source", exc)
        arrival = time.perf_counter()
        number: int | None = None
        try:
            number = self._frame_number(frame, index)
            prepared = self._prepare(frame)
            evidence = self._evidence(frame)
        except Exception as exc:
            return _Failure(index, number, "geometry", exc)
        return _Prepared(index, number, prepared, arrival, time.perf_counter() - arrival, evidence)

    def _worker(self, state: _Run) -> None:
        index = 0
        while not state.stop.is_set():
            item = self._take(state, index)
            while not state.stop.is_set():
                try:
                    state.out.put(item, timeout=0.05)
                    break
                except queue.Full:
                    continue
            if item is _END or isinstance(item, _Failure):
                return
            index += 1

    def _stop(self, state: _Run) -> None:
        """Stops the worker; one blocked inside the source (waiting for a frame that does not come)
        is left behind after ``stop_timeout_s`` (a daemon thread: it ends at its next frame)."""
        state.stop.set()
        if state.thread is not None:
            deadline = time.perf_counter() + self.stop_timeout_s
            while state.thread.is_alive() and time.perf_counter() < deadline:
                try:  # unblock a worker waiting on the full queue
                    while True:
                        state.out.get_nowait()
                except queue.Empty:
                    pass
                state.thread.join(timeout=0.05)
        with self._lock:
            if self._run is state:
                self._run = None

    # --- stages -----------------------------------------------------------------------------------
    def _heatmaps(self, frame: Any) -> Any:
        hm = frame.heatmaps if isinstance(frame, FrameInput) else frame
        if isinstance(hm, (np.ndarray, torch.Tensor)) and hm.ndim == 4:
            return hm[None]
        shape = getattr(hm, "shape", None)
        raise ValueError(f"frame: expected a FrameInput or heatmaps (V, J, H, W) / (V, H, W, J) of one frame, "
                         f"got {type(hm).__name__}{'' if shape is None else f' of shape {tuple(shape)}'}")

    def _prepare(self, frame: Any) -> PreparedInput | Any:
        """The first geometry stage of the torch model; the heatmaps themselves for the ONNX
        model, which runs its geometry with its networks."""
        if not isinstance(self.model, FasterVoxelPose):
            return self._heatmaps(frame)
        with torch.no_grad():
            return self.model.prepare(self._heatmaps(frame), self.rig)

    def _evidence(self, frame: Any) -> Evidence | None:
        return None if self.refiner is None else frame_evidence_of(self.model, frame)

    def _finish(self, item: _Prepared) -> PipelineResult:
        t0 = time.perf_counter()
        out = gated_model_output(self.model, item.prepared, self.rig, self.refiner, item.evidence, self.refine,
                                 self.keep_planes)
        t1 = time.perf_counter()
        people = frame_people(self.model, out, self.tracker, item.frame, self.refiner, item.evidence, self.refine)
        if self.smoother is not None:
            people = self.smoother.smooth(item.frame, people)
        done = time.perf_counter()
        return FrameResult(item.frame, people, out, index=item.index, arrival_s=item.arrival_s,
                           latency_s=done - item.arrival_s, prepare_s=item.prepare_s, network_s=t1 - t0,
                           refine_s=done - t1)

    @staticmethod
    def _frame_number(frame: Any, index: int) -> int:
        return int(frame.frame) if isinstance(frame, FrameInput) else index

    # --- lifetime ---------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError("Pipeline: it is closed")

    def close(self) -> None:
        """Stops a run in progress (its worker thread) and refuses new frames."""
        state = self._run
        if state is not None:
            self._stop(state)
        self._closed = True

    def __enter__(self) -> "Pipeline":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _raise(failure: _Failure) -> None:
    where = f"frame index {failure.index}" + ("" if failure.frame is None else f" (frame {failure.frame})")
    failure.error.add_note(f"fastervoxelpose.Pipeline: in the {failure.stage} stage of {where}")
    raise failure.error


def run_inference(model: InferenceModel, rig: CameraRig, frames: Iterable[FrameInput],
                  on_result: Callable[[PipelineResult, FrameInput], None] | None = None,
                  track: bool = True, progress: Any = None,
                  tracker_config: TrackerConfig | None = None, tracker: PoseTracker | None = None,
                  refine: str = "full", refine_config: RefineConfig | None = None,
                  keep_planes: bool = False) -> InferenceStats:
    """Runs ``model`` (torch, or the ONNX networks in an :class:`OnnxModel`) on each frame as it
    arrives, frame by frame (a :class:`Pipeline` with ``overlap=False``), and calls
    ``on_result(result, frame_input)`` (which may keep ``result.output``, the :class:`PoseOutput`
    or :class:`OnnxOutput`, for pictures: with ``keep_planes`` it holds the person planes too). The poses are verified and refined with each frame's 2D
    evidence (``refine``: ``"full"``, ``"verify"``, or ``"none"`` for the network's poses alone;
    ``refine_config``, :mod:`fastervoxelpose.refine`). ``track`` gives ids with a
    :class:`~fastervoxelpose.tracking.tracker.PoseTracker` (``tracker_config``, default
    :data:`STREAM_TRACKING`), or ``tracker`` when given (e.g. one that has seen earlier frames);
    frame numbers must then increase. Returns the timing statistics. (The same frames in
    several worker processes: :mod:`fastervoxelpose.runtime.frame_workers`.)"""
    pipeline = Pipeline(model, rig, track=track and tracker is None, tracker_config=tracker_config, overlap=False,
                        warm_up=False, refine=refine, refine_config=refine_config, keep_planes=keep_planes)
    if track and tracker is not None:
        pipeline.tracker = tracker
    source = _Timed(frames)  # its last frame goes to on_result
    try:
        for result in pipeline.run(source):
            if on_result is not None:
                on_result(result, source.last)
            if progress is not None:
                progress.update(1)
    finally:
        pipeline.close()
    return pipeline.stats


class _Timed:
    """An iterable of frames that keeps the time spent waiting for them and the last one."""

    def __init__(self, frames: Iterable[Any]):
        self._frames = iter(frames)
        self.seconds = 0.0
        self.last: Any = None

    def __iter__(self) -> Iterator[Any]:
        return self

    def __next__(self) -> Any:
        t0 = time.perf_counter()
        try:
            self.last = next(self._frames)
        finally:
            self.seconds += time.perf_counter() - t0
        return self.last

    def next_rendered(self) -> Any:
        """The next frame, its heatmaps rendered when a source deferred them (timed as input)."""
        frame = next(self)
        if isinstance(frame, FrameInput) and frame.heatmaps is None:
            t0 = time.perf_counter()
            frame = frame.rendered()
            self.seconds += time.perf_counter() - t0
        return frame
