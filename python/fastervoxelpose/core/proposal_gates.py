"""Proposal gates: a caller's per-frame filter of the detector's proposals, applied before the
joint network (``FasterVoxelPose.forward`` and ``OnnxModel.__call__``, ``proposal_gates=``). The
one the package ships is the refinement's (:mod:`fastervoxelpose.refine.gate`); this module holds
only the contract, numpy and torch-free, so that the torch model and the ONNX path share it."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

__all__ = ["ProposalGate", "apply_proposal_gates"]

#: A frame's proposal gate: roots ``(K, 3)`` world mm (float64) -> ``(K,)`` bool, which to keep.
ProposalGate = Callable[[np.ndarray], np.ndarray]


def apply_proposal_gates(gates: Sequence[ProposalGate | None], roots: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """A batch's ``valid`` ``(B, K)`` after each frame's gate (None: that frame is not gated),
    which sees only the valid proposals' roots (``roots`` ``(B, K, 3)``).

    Raises:
        ValueError: not one gate per frame, or a gate that does not answer one bool per root.
    """
    if len(gates) != len(valid):
        raise ValueError(f"proposal_gates: expected one per frame of the batch ({len(valid)}), got {len(gates)}")
    out = np.array(valid, dtype=bool, copy=True)
    for b, gate in enumerate(gates):
        idx = np.flatnonzero(out[b])
        if gate is None or not len(idx):
            continue
        keep = np.asarray(gate(np.asarray(roots[b, idx], dtype=np.float64)))
        if keep.shape != (len(idx),) or keep.dtype != bool:
            raise ValueError(f"proposal_gates[{b}]: expected ({len(idx)},) bool, one per root, got "
                             f"{keep.dtype} {keep.shape}")
        out[b, idx] = keep
    return out
