"""The one wrapper of the compiled Rust core (``fastervoxelpose._core``): every other module reaches
the kernels through this one, the torch :class:`~fastervoxelpose.volume.VolumeBuilder` and the
torch-free :class:`~fastervoxelpose.runtime.onnx.OnnxModel` alike. It imports no torch.

The kernels: :class:`Rig` (packed cameras), :class:`Heatmaps` (one frame's heatmaps, bilinear
taps), :class:`SamplingTable` (the cached voxel-to-pixel table: the volume, the bird's-eye map,
height columns), :func:`person_planes` (the three box-masked planes per proposal),
:func:`project_points` and :func:`required_table_bytes`; for the refinement (:mod:`fastervoxelpose.refine`),
:class:`Cameras` (a rig with its lens models) and :func:`project_pixels`, :func:`undistort_pixels`,
:func:`triangulate_points`, :func:`heatmap_peaks`, :func:`keypoint_costs`; :data:`DEFAULT_MEMORY_LIMIT_BYTES` caps
what one table or output may take. A new kernel of the Rust core is exposed here.

Threads: the core runs its kernels on a thread pool of its own (not rayon's global pool), which every
process builds for itself on first use: a worker forked from a process that already used the
core (a ``torch.utils.data.DataLoader`` worker, a ``multiprocessing`` fork) gets a fresh pool
instead of inheriting one whose threads do not exist in it. The thread count is process-wide and
inherited by forked children. It is apart from torch's (``torch.set_num_threads``), which the
networks use.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

from .. import _core
from .validation import positive_int

__all__ = ["Rig", "Heatmaps", "SamplingTable", "person_planes", "project_points", "required_table_bytes",
           "Cameras", "project_pixels", "undistort_pixels", "triangulate_points", "heatmap_peaks", "keypoint_costs",
           "DEFAULT_MEMORY_LIMIT_BYTES", "simd_path", "set_num_threads", "get_num_threads", "num_threads"]

Rig = _core.Rig
Heatmaps = _core.Heatmaps
SamplingTable = _core.SamplingTable
person_planes = _core.person_planes
project_points = _core.project_points
required_table_bytes = _core.required_table_bytes
Cameras = _core.Cameras
project_pixels = _core.project_pixels
undistort_pixels = _core.undistort_pixels
triangulate_points = _core.triangulate_points
heatmap_peaks = _core.heatmap_peaks
keypoint_costs = _core.keypoint_costs

#: Requests whose sampling table or output would exceed this fail with a clear error (2 GiB).
DEFAULT_MEMORY_LIMIT_BYTES = 2 << 30


def simd_path() -> tuple[str, str] | None:
    """The SIMD path the kernels chose on this CPU and why, or ``None`` for a compiled core older
    than this package (rebuild it: ``scripts/setup.sh``)."""
    return _core.simd_path() if hasattr(_core, "simd_path") else None


def set_num_threads(threads: int | None) -> None:
    """Sets the threads of the Rust core's kernels from the next kernel on.

    Args:
        threads: a positive count, or ``None`` for the default (``RAYON_NUM_THREADS`` if set,
            else one per core).

    Raises:
        ValueError: ``threads`` is not a positive integer or ``None``.
    """
    _core.set_num_threads(None if threads is None else positive_int(threads, "threads"))


def get_num_threads() -> int:
    """The threads the Rust core's kernels run on now."""
    return _core.get_num_threads()


@contextlib.contextmanager
def num_threads(threads: int | None) -> Iterator[None]:
    """Runs the Rust core's kernels on ``threads`` threads inside the ``with`` block, then
    restores the previous setting (also on an exception). Process-wide, like
    :func:`set_num_threads`: other Python threads' kernels use the same count meanwhile.

    Raises:
        ValueError: ``threads`` is not a positive integer or ``None``.
    """
    previous = _core.requested_num_threads()
    set_num_threads(threads)
    try:
        yield
    finally:
        _core.set_num_threads(previous)
