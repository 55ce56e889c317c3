"""The threads of the Rust volume core.

The core runs its kernels on a thread pool of its own (not rayon's global pool), which every
process builds for itself on first use: a worker forked from a process that already used the
core (a ``torch.utils.data.DataLoader`` worker, a ``multiprocessing`` fork) gets a fresh pool
instead of inheriting one whose threads do not exist in it. The thread count is process-wide and
inherited by forked children. It is apart from torch's (``torch.set_num_threads``), which the
networks use.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

from . import _core
from ._validation import positive_int

__all__ = ["set_num_threads", "get_num_threads", "num_threads"]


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
