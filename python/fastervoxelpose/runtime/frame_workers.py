"""Frames in flight in worker processes: the throughput of several CPU cores for runs over files.

On a CPU, one process that runs each frame's networks on N threads uses the cores less well than
N processes that each run whole frames on one thread: onnxruntime reaches 64 % of a core's FMA
peak on one thread and 44 % on two, and the Python glue between the stages holds the GIL, so
threads cannot overlap frames (docs/PERFORMANCE.md). :class:`FrameWorkers` starts K processes,
each of which then gets its own copy of the model and runs it on one thread. They are spawned
(fresh interpreters: the parent's thread pools, OpenBLAS's, OpenMP's and rayon's, are never
forked), which takes ~2 s (importing torch), so start them early, before the model is loaded,
and give the model to :meth:`FrameWorkers.run`; :func:`run_in_workers` does both. The frames go
out in order, their heatmaps through shared memory (one slot per frame in flight: a 5-view
frame is ~11 MB, which a pipe would copy twice), each worker runs the model, the proposal gate
and the verification and refinement on the frames it gets, and the people come back in any
order; the parent puts them back in order and gives the ids there, so the output is that of the
serial run on one thread. At most ``2 x K`` frames are in flight (memory bound); the parent
keeps each one until its result is handed on.

A worker's error reaches the caller as the original exception with a note naming the frame; a
worker that dies (killed, out of memory) stops the run with an error naming it; an interrupt of
the parent stops the workers, which also end by themselves when the parent is gone.
"""
from __future__ import annotations

import multiprocessing
import os
import pickle
import queue
import signal
import time
from dataclasses import dataclass, replace
from multiprocessing import shared_memory
from typing import Any, Callable, Iterable

import numpy as np
import torch

from ..core.cameras import CameraRig
from ..io.results import FrameResult, Person
from ..io.sources import FrameInput
from ..models import FasterVoxelPose
from ..refine import RefineConfig, Refiner, check_mode
from ..tracking.tracker import PoseTracker
from .onnx import OnnxModel
from .pipeline import (InferenceStats, _Failure, _raise, frame_evidence_of, gated_model_output, track_people,
                       untracked_people)

__all__ = ["FrameWorkers", "run_in_workers", "WorkerDied"]

#: how often a parent waiting for a result checks that its workers live, and a worker that its
#: parent does
_POLL_S = 0.5

#: signal masks are POSIX (Windows has no process groups to signal)
_SIGNAL_MASKS = hasattr(signal, "pthread_sigmask")


class WorkerDied(RuntimeError):
    """A frame worker process ended without being asked to (killed, out of memory)."""


@dataclass(frozen=True)
class _Setup:
    """What a worker needs to rebuild the parent's model: the torch model pickled, or the ONNX
    export folder with the adapted config; and the rig and refinement settings."""

    model: bytes
    rig: CameraRig
    refine: str
    refine_config: RefineConfig | None


def _portable(model: Any) -> bytes:
    if isinstance(model, OnnxModel):  # sessions do not pickle: the worker opens the folder again
        return pickle.dumps(("onnx", str(model.folder), model.providers, model.config))
    return pickle.dumps(("torch", model))


def _rebuilt(blob: bytes) -> Any:
    kind, *rest = pickle.loads(blob)
    if kind == "onnx":
        folder, providers, config = rest
        model = OnnxModel(folder, threads=1, providers=providers)
        model.config = config
        return model
    return rest[0].eval()


def _serve(setups: Any, tasks: Any, results: Any, parent: int) -> None:
    """A worker's loop: one :class:`_Setup` from ``setups`` (the model for a run), then
    ``(index, frame, slot)`` tasks in (``slot``: where the frame's heatmaps are, or None),
    ``(index, people, roots, render_s, network_s, refine_s, error)`` out, until a ``None`` task
    or the parent's end."""
    from ..core.allocator import keep_freed_memory
    from ..core.kernels import set_num_threads as set_core_threads

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent decides
    if _SIGNAL_MASKS:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked at the start (FrameWorkers)
    torch.set_num_threads(1)
    set_core_threads(1)
    keep_freed_memory()
    setup = _get(setups, parent)
    if setup is None:
        return
    failed: Exception | None = None
    try:
        model = _rebuilt(setup.model)
        refiner = (Refiner(setup.rig, model.config.skeleton, setup.refine_config, model.config.root_joints)
                   if setup.refine != "none" else None)
    except Exception as exc:  # the parent raises it on the first frame's result
        model, refiner, failed = None, None, _picklable(exc)
    mapped: dict[str, shared_memory.SharedMemory] = {}
    while True:
        task = _get(tasks, parent)
        if task is None:
            for block in mapped.values():
                block.close()
            return
        index, frame, slot = task
        if failed is not None:
            results.put((index, None, None, 0.0, 0.0, 0.0, failed))
            continue
        try:
            if slot is not None:
                frame = replace(frame, heatmaps=_attached(mapped, *slot))
            results.put((index, *_process(model, refiner, setup, frame), None))
        except Exception as exc:  # back to the parent, which raises it with the frame named
            results.put((index, None, None, 0.0, 0.0, 0.0, _picklable(exc)))
        frame = None  # no view of a shared block outlives its frame


def _process(model: Any, refiner: Refiner | None, setup: _Setup, frame: FrameInput
             ) -> tuple[list[Person], np.ndarray, float, float, float]:
    """One frame in a worker: its people and roots, and its render, network and refine seconds."""
    t_in = time.perf_counter()
    frame = frame.rendered()  # a source's deferred rendering runs here, on this worker's core
    if frame.heatmaps is None:
        raise ValueError(f"frame {frame.frame}: no heatmaps and nothing to render them from")
    t0 = time.perf_counter()
    evidence = frame_evidence_of(model, frame) if refiner is not None else None
    out = gated_model_output(model, frame.heatmaps[None], setup.rig, refiner, evidence, setup.refine)
    t1 = time.perf_counter()
    people, roots = untracked_people(model, out, refiner, evidence, setup.refine)
    return people, roots, t0 - t_in, t1 - t0, time.perf_counter() - t1


def _attached(mapped: dict[str, shared_memory.SharedMemory], name: str, shape: tuple[int, ...],
              dtype: str) -> np.ndarray:
    """The array in the parent's shared block ``name`` (attached once per block)."""
    if name not in mapped:
        mapped[name] = shared_memory.SharedMemory(name)
    return np.ndarray(shape, np.dtype(dtype), buffer=mapped[name].buf)


class _Slots:
    """The parent's shared blocks for the heatmaps of the frames in flight, one per frame; a
    block grows (a new one) when a frame needs more room. A slot is reused only after its frame's
    result came back, so a worker never reads a block that is being written."""

    def __init__(self, count: int) -> None:
        self.blocks: list[shared_memory.SharedMemory | None] = [None] * count
        self.free = list(range(count))
        self.of_frame: dict[int, int] = {}

    def put(self, index: int, heatmaps: Any) -> tuple[str, tuple[int, ...], str]:
        array = np.ascontiguousarray(heatmaps.numpy() if isinstance(heatmaps, torch.Tensor) else heatmaps)
        slot = self.free.pop()
        block = self.blocks[slot]
        if block is None or block.size < array.nbytes:
            if block is not None:
                block.close()
                block.unlink()
            block = self.blocks[slot] = shared_memory.SharedMemory(create=True, size=max(array.nbytes, 1))
        np.ndarray(array.shape, array.dtype, buffer=block.buf)[...] = array
        self.of_frame[index] = slot
        return block.name, array.shape, array.dtype.str

    def release(self, index: int) -> None:
        if index in self.of_frame:
            self.free.append(self.of_frame.pop(index))

    def close(self) -> None:
        for block in self.blocks:
            if block is not None:
                block.close()
                block.unlink()
        self.blocks = []


def _get(q: Any, parent: int) -> Any:
    """The next item of ``q``; None once the parent is gone."""
    while True:
        try:
            return q.get(timeout=_POLL_S)
        except queue.Empty:
            if os.getppid() != parent:
                return None


def _picklable(exc: Exception) -> Exception:
    try:
        pickle.dumps(exc)
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


class FrameWorkers:
    """K frame worker processes (see the module docstring), waiting for a model; one run.

    Args:
        workers: the processes (one core each).

    Use it as a context manager, or call :meth:`close`: the workers end then.
    """

    def __init__(self, workers: int) -> None:
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
        self.workers = workers
        context = multiprocessing.get_context("spawn")
        self._setups = [context.Queue() for _ in range(workers)]
        self._tasks, self._results = context.Queue(), context.Queue()
        self._procs = [context.Process(target=_serve, args=(q, self._tasks, self._results, os.getpid()), daemon=True,
                                       name=f"fastervoxelpose-frames-{i}") for i, q in enumerate(self._setups)]
        # Ctrl-C reaches the whole process group, the workers too, which would print the traceback
        # of their half-done imports: they start with SIGINT blocked (a spawned child inherits the
        # signal mask through fork and exec) and ignore it once they run; the parent, unblocked
        # again, gets any Ctrl-C of the meantime then, and stops the workers.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if _SIGNAL_MASKS else None
        try:
            for p in self._procs:
                p.start()
        finally:
            if blocked is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        self._used = self._closed = False

    def run(self, model: Any, rig: CameraRig, frames: Iterable[FrameInput],
            on_result: Callable[[FrameResult, FrameInput], None] | None = None,
            tracker: PoseTracker | None = None, progress: Any = None, refine: str = "full",
            refine_config: RefineConfig | None = None) -> InferenceStats:
        """Runs ``model`` (a CPU :class:`FasterVoxelPose` or an :class:`OnnxModel`) on ``frames``
        in the workers and calls ``on_result(result, frame)`` in frame order; ``tracker`` (None:
        no ids) gives the ids there. The results have no ``output`` (the network outputs stay in
        the workers). Returns the run's statistics; their per-frame model time is a worker's, so
        ``fps`` is the run's throughput. The workers end with the run."""
        if self._used:
            raise RuntimeError("FrameWorkers.run: these workers have run (start new ones)")
        self._used = True
        slots = _Slots(2 * self.workers)
        try:
            if not isinstance(model, (FasterVoxelPose, OnnxModel)):
                raise ValueError(f"model: expected a FasterVoxelPose or an OnnxModel, got {type(model).__name__}")
            if isinstance(model, FasterVoxelPose) and next(model.parameters()).device.type != "cpu":
                raise ValueError("model: frame workers run CPU models (a GPU runs the frames of one process)")
            setup = _Setup(_portable(model), rig, check_mode(refine), refine_config)
            for q in self._setups:
                q.put(setup)
            return self._run(model, frames, on_result, tracker, progress, slots)
        finally:
            self.close()  # the workers first: none may read a block after it is gone
            slots.close()

    def _run(self, model: Any, frames: Iterable[FrameInput], on_result: Callable[[FrameResult, FrameInput], None] | None,
             tracker: PoseTracker | None, progress: Any, slots: _Slots) -> InferenceStats:
        stats = InferenceStats()
        start = time.perf_counter()
        workers, tasks = self.workers, self._tasks
        pending: dict[int, tuple[FrameInput, float]] = {}  # sent, not yet handed on: the frame, its arrival
        done: dict[int, tuple[Any, ...]] = {}  # results that came before an earlier frame's
        source, sent, handed = iter(frames), 0, 0
        exhausted = False
        try:
            while not exhausted or handed < sent:
                while not exhausted and sent - handed < 2 * workers:
                    t0 = time.perf_counter()
                    try:
                        frame = next(source)
                    except StopIteration:
                        exhausted = True
                        break
                    except Exception as exc:
                        _raise(_Failure(sent, None, "source", exc))
                    arrival = time.perf_counter()
                    stats.input_s += arrival - t0
                    if not isinstance(frame, FrameInput):
                        raise ValueError(f"frames: expected FrameInput items, got {type(frame).__name__}")
                    pending[sent] = (frame, arrival)
                    slot = None if frame.heatmaps is None else slots.put(sent, frame.heatmaps)
                    # the heatmaps go through the slot, the images stay here (overlays)
                    tasks.put((sent, replace(frame, heatmaps=None, images=None), slot))
                    sent += 1
                while handed not in done and handed < sent:
                    index, *rest = _next_result(self._results, self._procs)
                    done[index] = tuple(rest)
                if handed in done:
                    people, roots, render_s, network_s, refine_s, error = done.pop(handed)
                    slots.release(handed)
                    stats.input_s += render_s
                    frame, arrival = pending.pop(handed)
                    if error is not None:
                        _raise(_Failure(handed, frame.frame, "networks", error))
                    result = _tracked(handed, frame, arrival, people, roots, network_s, refine_s, tracker,
                                      model.config.num_joints)
                    stats.add(result)
                    stats.total_s = time.perf_counter() - start
                    if on_result is not None:
                        on_result(result, frame)
                    if progress is not None:
                        progress.update(1)
                    handed += 1
        finally:
            stats.total_s = time.perf_counter() - start
        return stats

    def close(self) -> None:
        """Asks every worker to end, waits a little, then ends the ones still running."""
        if self._closed:
            return
        self._closed = True
        procs = self._procs
        for q in [*self._setups, *([self._tasks] * len(procs))]:
            try:
                q.put_nowait(None)
            except Exception:  # a closed or broken queue: the workers end when the parent is gone
                break
        deadline = time.perf_counter() + 5.0
        for p in procs:
            p.join(timeout=max(0.0, deadline - time.perf_counter()))
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join(timeout=1.0)
        for q in [*self._setups, self._tasks, self._results]:
            q.cancel_join_thread()  # frames still buffered for workers that are gone must not block the exit
            q.close()

    def __enter__(self) -> "FrameWorkers":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_in_workers(model: Any, rig: CameraRig, frames: Iterable[FrameInput], workers: int,
                   on_result: Callable[[FrameResult, FrameInput], None] | None = None,
                   tracker: PoseTracker | None = None, progress: Any = None, refine: str = "full",
                   refine_config: RefineConfig | None = None) -> InferenceStats:
    """:meth:`FrameWorkers.run` in ``workers`` new processes."""
    with FrameWorkers(workers) as pool:
        return pool.run(model, rig, frames, on_result, tracker, progress, refine, refine_config)


def _next_result(results: Any, procs: list[Any]) -> tuple[Any, ...]:
    """The next result of any worker; a worker that died stops the run (it may have held a frame)."""
    while True:
        dead = [p for p in procs if not p.is_alive()]
        if dead:
            raise WorkerDied(f"frame worker {dead[0].name} (pid {dead[0].pid}) ended with exit code "
                             f"{dead[0].exitcode} during the run (killed, or out of memory?)")
        try:
            return results.get(timeout=_POLL_S)
        except queue.Empty:
            continue


def _tracked(index: int, frame: FrameInput, arrival: float, people: list[Person], roots: np.ndarray,
             network_s: float, refine_s: float, tracker: PoseTracker | None, num_joints: int) -> FrameResult:
    t0 = time.perf_counter()
    if tracker is not None:
        people = track_people(tracker, people, roots, num_joints, frame.frame)
    done = time.perf_counter()
    return FrameResult(frame.frame, people, None, index=index, arrival_s=arrival, latency_s=done - arrival,
                       network_s=network_s, refine_s=refine_s + done - t0)
