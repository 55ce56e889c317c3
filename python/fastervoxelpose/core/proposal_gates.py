"""Proposal gates: a caller's per-frame filter of the detector's proposals, applied before the
joint network (``FasterVoxelPose.forward`` and ``OnnxModel.__call__``, ``proposal_gates=``). The
one the package ships is the refinement's (:mod:`fastervoxelpose.refine.gate`); this module holds
only the contract, numpy and torch-free, so that the torch model and the ONNX path share it.

A gate may also *recover* proposals (:class:`RecoveringGate`, the refinement's with keypoint
evidence, :mod:`fastervoxelpose.refine.recovery`): roots of people the detector missed, which the
models put into the frame's free slots (:func:`recovered_proposals`) before the joint network runs."""

from __future__ import annotations

from typing import Callable, Protocol, Sequence, runtime_checkable

import numpy as np

__all__ = ["ProposalGate", "RecoveringGate", "apply_proposal_gates", "recovered_proposals"]

#: A frame's proposal gate: roots ``(K, 3)`` world mm (float64) -> ``(K,)`` bool, which to keep.
ProposalGate = Callable[[np.ndarray], np.ndarray]


@runtime_checkable
class RecoveringGate(Protocol):
    """A proposal gate that also proposes: ``recover(roots)`` takes the roots ``(K, 3)`` that
    passed the gate and returns the roots ``(M, 3)`` (world mm, best first) of people they miss."""

    def __call__(self, roots: np.ndarray) -> np.ndarray: ...

    def recover(self, roots: np.ndarray) -> np.ndarray: ...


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


def recovered_proposals(gates: Sequence[ProposalGate | None], roots: np.ndarray, valid: np.ndarray,
                        cells: np.ndarray, origin_mm: Sequence[float], spacing_mm: Sequence[float],
                        shape: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each :class:`RecoveringGate`'s recovered roots in its frame's free slots.

    Args:
        gates: one per frame (as :func:`apply_proposal_gates` took them).
        roots, valid, cells: ``(B, K, 3)`` world mm, ``(B, K)`` bool (after the gates) and
            ``(B, K, 2)`` the slots' bird's-eye cells.
        origin_mm, spacing_mm, shape: the capture space's voxel grid (x, y, z).

    Returns:
        ``roots`` ``(B, K', 3)``, ``valid``, ``cells`` and ``recovered`` ``(B, K')`` bool (the
        slots that hold a recovered root). The recovered roots take the slots that are not
        valid; where a frame has too few, ``K' - K`` slots are added to every frame (not valid,
        cell 0, root 0, where they hold nothing). A root outside the space is dropped.

    Raises:
        ValueError: a gate that does not answer ``(M, 3)`` roots.
    """
    roots, valid, cells = np.asarray(roots, dtype=np.float64), np.asarray(valid, dtype=bool), np.asarray(cells)
    origin, spacing = np.asarray(origin_mm, np.float64), np.asarray(spacing_mm, np.float64)
    top = origin + spacing * (np.asarray(shape, np.float64) - 1)
    extras: list[np.ndarray] = []
    for b, gate in enumerate(gates):
        extra = np.zeros((0, 3))
        if isinstance(gate, RecoveringGate):
            extra = np.asarray(gate.recover(roots[b, valid[b]]), dtype=np.float64)
            if extra.ndim != 2 or extra.shape[1] != 3:
                raise ValueError(f"proposal_gates[{b}].recover: expected (M, 3) roots, got shape {extra.shape}")
            extra = extra[((extra >= origin) & (extra <= top)).all(axis=1)]
        extras.append(extra)
    B, K = valid.shape
    more = max([len(e) - int((~valid[b]).sum()) for b, e in enumerate(extras)] + [0])
    roots = np.concatenate([roots, np.zeros((B, more, 3))], axis=1)
    valid = np.concatenate([valid, np.zeros((B, more), bool)], axis=1)
    cells = np.concatenate([cells, np.zeros((B, more, 2), cells.dtype)], axis=1)
    recovered = np.zeros_like(valid)
    for b, extra in enumerate(extras):
        slots = np.flatnonzero(~valid[b])[:len(extra)]
        roots[b, slots], valid[b, slots], recovered[b, slots] = extra, True, True
        cells[b, slots] = np.round((extra[:, :2] - origin[:2]) / spacing[:2]).astype(cells.dtype)
    return roots, valid, cells, recovered
