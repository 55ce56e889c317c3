"""glibc malloc settings for a process that runs the same work over and over (the CPU training
loop, ``infer``): keep freed memory for reuse.

By default glibc serves every block above a (dynamic, 128 KiB to 32 MiB) threshold with its own
``mmap`` and unmaps it on ``free``; and it returns the heap's free top to the OS above 128 KiB.
A training step allocates and frees the same large tensors (activations, their gradients) every
step, so each step page-faults them all in again: on a 2-core AMD EPYC this was half of the
step's time (``fastervoxelpose bench train``: ``malloc`` against ``baseline``). An inference
frame does the same with its prepared heatmaps (14.6 MB for 5 views of 200 x 152 x 17) and the
networks' inputs and outputs: the preparation took 5-6.5 ms instead of 3.1 ms, and a 4-person
frame of the CPU family 58-62 ms instead of 51-54 ms (docs/PERFORMANCE.md). With
:func:`keep_freed_memory` blocks up to 32 MiB (glibc's largest threshold) come from the heap and
freed memory stays mapped, so the process keeps its peak footprint instead. It changes the whole
process's allocator, so the package's commands call it (training, ``infer``, ``demo``, ``bench``);
the library itself (``Pipeline``, the models) never does: an embedding program decides.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

__all__ = ["keep_freed_memory", "MMAP_THRESHOLD", "TRIM_THRESHOLD", "TOP_PAD"]

log = logging.getLogger(__name__)

# mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
#: blocks up to this size come from the heap (glibc's maximum on 64-bit)
MMAP_THRESHOLD = 32 << 20
#: free heap top kept mapped up to this size
TRIM_THRESHOLD = 4 << 30
#: extra heap grown per request
TOP_PAD = 256 << 20

_done = False


def keep_freed_memory() -> bool:
    """Sets the three ``mallopt`` parameters once per process; False where the C library is not
    glibc (nothing changes there)."""
    global _done
    if _done:
        return True
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        log.debug("allocator: no glibc mallopt; malloc left as it is")
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = all(mallopt(param, value) == 1 for param, value in
             ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD), (_M_TOP_PAD, TOP_PAD)))
    if not ok:
        log.warning("allocator: mallopt refused a setting; malloc may still unmap freed tensors")
    _done = ok
    return ok
