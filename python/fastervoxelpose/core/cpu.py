"""What this CPU is and can do, read from ``/proc/cpuinfo`` at run time (machines differ: an
Intel Xeon with AMX runs bf16 CNNs 2x faster than fp32, an AMD EPYC with AVX-512 BF16 (Zen 5)
1.2-1.5x faster, an AVX2-only AMD EPYC (Zen 3) 6-7x slower)."""

from __future__ import annotations

import functools
import platform
from pathlib import Path

__all__ = ["cpu_model", "cpu_flags", "has_native_bf16"]


@functools.lru_cache(maxsize=1)
def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or what ``platform`` knows."""
    for line in _cpuinfo().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def cpu_flags() -> set[str]:
    """The CPU's feature flags (empty where ``/proc/cpuinfo`` is not there)."""
    for line in _cpuinfo().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def has_native_bf16(flags: set[str] | None = None) -> bool:
    """True when the CPU has bf16 matrix instructions (AMX or AVX-512 BF16), the only CPUs where
    torch's bf16 CNNs beat its fp32 (training: 1.4x on Zen 5's AVX-512 BF16)."""
    flags = cpu_flags() if flags is None else flags
    return "amx_bf16" in flags or "avx512_bf16" in flags
