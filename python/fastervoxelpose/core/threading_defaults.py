"""The OpenMP spin-wait default of the command line and the benchmarks.

torch's CPU wheels use GNU libgomp, whose idle threads spin for ``GOMP_SPINCOUNT`` iterations
(300,000 by default) before they sleep. On a 2-core machine a long spin is catastrophic as soon as
another process holds a core (a frame ran 4-10x slower beside one busy process), and no spin
(``OMP_WAIT_POLICY=PASSIVE``) costs ~40% on an idle machine, because every one of a frame's ~100
small convolutions then wakes its threads from sleep. A short spin keeps both: `fastervoxelpose
bench threads` measured 86.7 ms per frame idle (default 82-90, PASSIVE 127) and 177 ms beside a busy
process (default 575-850, PASSIVE 154-167). The variables are read once, when torch is imported.
"""

from __future__ import annotations

import os
from typing import MutableMapping

#: Spin iterations before an idle libgomp thread sleeps (see the module documentation).
SHORT_SPIN_COUNT = "3000"


def set_default_spin(env: MutableMapping[str, str] = os.environ) -> None:
    """Sets ``GOMP_SPINCOUNT`` to :data:`SHORT_SPIN_COUNT` unless the user chose a spin policy
    (``GOMP_SPINCOUNT`` or ``OMP_WAIT_POLICY``); only effective before torch is imported."""
    if "GOMP_SPINCOUNT" not in env and "OMP_WAIT_POLICY" not in env:
        env["GOMP_SPINCOUNT"] = SHORT_SPIN_COUNT


def spin_setting(env: MutableMapping[str, str] = os.environ) -> str:
    """The spin policy in ``env``, for reports."""
    parts = [f"{k}={env[k]}" for k in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT") if k in env]
    return ", ".join(parts) if parts else "OpenMP default"


def long_spin_note(slowed: str) -> str | None:
    """A note for a benchmark's output when the environment leaves libgomp's long spin on (``None``
    otherwise); ``slowed`` says what it slows down."""
    if spin_setting() != "OpenMP default":
        return None
    return (f"note: neither GOMP_SPINCOUNT nor OMP_WAIT_POLICY is set: beside any other busy process torch's "
            f"long-spinning OpenMP threads can slow {slowed} (the fastervoxelpose command sets "
            f"GOMP_SPINCOUNT={SHORT_SPIN_COUNT}; see `bench threads`)")
