"""Inference without PyTorch: the four networks in onnxruntime, the geometry in the Rust core.

``fastervoxelpose export onnx --model NAME --out DIR`` writes ``birds_eye.onnx``,
``height.onnx``, ``plane.onnx``, ``weight.onnx`` and ``config.json`` (the
:class:`~fastervoxelpose.core.config.ModelConfig`); :class:`OnnxModel` runs a frame the way
:class:`fastervoxelpose.models.FasterVoxelPose` does at inference (docs/METHOD.md §0):

1. bird's-eye map of the view-averaged volume (``_core.SamplingTable.bev``), with
   ``coverage_input`` followed by the rig's coverage maps (:mod:`fastervoxelpose.core.coverage`),
2. ``birds_eye.onnx``, 3x3 NMS and top-K in numpy, height columns (``SamplingTable.columns``),
3. ``height.onnx``, parabolic sub-bin height, roots, scores and boxes,
4. the box-masked person planes (``_core.person_planes``), ``plane.onnx``, the soft-argmax,
   ``weight.onnx`` and the per-axis weighted fusion, all in float32 numpy.

This module imports numpy, onnxruntime and the package's torch-free parts only (``cameras``,
``config``, ``coverage``, ``geometry``, ``space`` and the compiled ``_core``); it never imports torch.

>>> from fastervoxelpose.runtime.onnx import OnnxModel   # doctest: +SKIP
>>> model = OnnxModel("shelf_onnx/")                     # doctest: +SKIP
>>> out = model(heatmaps, rig)   # heatmaps (B, V, H, W, J) or (B, V, J, H, W), numpy  # doctest: +SKIP
>>> out.poses[out.valid]         # (P, J, 3) world mm                                  # doctest: +SKIP
"""

from __future__ import annotations

import json
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core import kernels
from ..core.cameras import CameraRig
from ..core.array_ops import (PLANE_AXES, fuse_planes, height_from_heatmap, proposal_scores, proposal_xy,
                              soft_argmax_2d, top_k_peaks)
from ..core.config import ModelConfig
from ..core.coverage import coverage_maps, image_masks
from ..core.geometry import HeatmapGeometry
from ..core.proposal_gates import ProposalGate, apply_proposal_gates, recovered_proposals
from ..core.space import Space

__all__ = ["NETWORKS", "OnnxOutput", "OnnxModel"]

#: file stem -> (input names, output names) of the exported networks.
NETWORKS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "birds_eye": (("bev",), ("heatmap", "size", "offset")),
    "height": (("columns",), ("height",)),
    "plane": (("planes",), ("maps",)),
    "weight": (("maps",), ("weights",)),
}
_MAX_CACHED_TABLES = 8


@dataclass
class OnnxOutput:
    """The inference fields of :class:`fastervoxelpose.models.PoseOutput`, as numpy arrays:
    ``poses`` (B, K, J, 3) mm (zero where not ``valid``), ``scores`` (B, K), ``valid`` (B, K),
    ``roots`` (B, K, 3), ``boxes`` (B, K, 2) mm, ``plane_poses`` (B, K, 3, J, 2),
    ``plane_weights`` (B, K, 3, J), ``joint_confidence`` (B, K), ``bev_heatmap`` (B, X, Y),
    ``height_heatmaps`` (B, K, Z), ``recovered`` (B, K); with ``keep_planes``, ``person_planes``
    (B, K, 3, J, N, N),
    ``cube_origins`` (B, K, 3) and ``cube_spacing_mm`` (None otherwise)."""

    poses: np.ndarray
    scores: np.ndarray
    valid: np.ndarray
    roots: np.ndarray
    boxes: np.ndarray
    plane_poses: np.ndarray
    plane_weights: np.ndarray
    joint_confidence: np.ndarray
    bev_heatmap: np.ndarray
    height_heatmaps: np.ndarray
    recovered: np.ndarray | None = None
    person_planes: np.ndarray | None = None
    cube_origins: np.ndarray | None = None
    cube_spacing_mm: float | None = None


def _gather_cells(maps: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """``(B, C, X, Y)`` at ``(B, K, 2)`` cells -> ``(B, K, C)``."""
    b = np.arange(maps.shape[0])[:, None]
    return maps[b, :, cells[..., 0], cells[..., 1]]  # advanced indices first: (B, K, C)


# --- the model -----------------------------------------------------------------------------------
class OnnxModel:
    """The exported networks of one model in onnxruntime sessions, plus the geometry.

    Args:
        folder: what ``fastervoxelpose export onnx`` wrote.
        threads: onnxruntime intra-op threads (0: its default).
        providers: onnxruntime execution providers (default: CPU).

    ``config`` is the :class:`ModelConfig`; change it with :meth:`adapt` (another capture space
    or heatmap geometry: the networks are fully convolutional). The Rust sampling tables are
    cached per rig, like the torch model's volume builders.
    """

    def __init__(self, folder: str | Path, threads: int = 0, providers: Sequence[str] | None = None) -> None:
        import onnxruntime as ort  # type: ignore[import-untyped]

        self.folder = Path(folder)
        self.providers = list(providers or ["CPUExecutionProvider"])
        cfg_path = self.folder / "config.json"
        if not cfg_path.exists():
            raise FileNotFoundError(f"folder: {cfg_path} does not exist (write it with 'fastervoxelpose export onnx')")
        self.config = ModelConfig.from_dict(json.loads(cfg_path.read_text()))
        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = int(threads)
            options.inter_op_num_threads = 1
        # No spinning: onnxruntime's pool threads otherwise spin on after every run, on the cores
        # the Rust core, numpy and the next stage need. With --threads 2 on the 2-core AMD EPYC,
        # infer on the Pose2Sim trial ran at 9.8-10.7 frames/s spinning and 24.6-30.0 without
        # (one thread, which has no pool: 22.3-25.0) (docs/PERFORMANCE.md).
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        # The height network's input is ten 1D columns a frame: a second thread costs more than it
        # gives (AMD EPYC, (10, 17, 20) columns: 2.18 ms on one thread, 2.68 ms on two).
        single = ort.SessionOptions()
        single.intra_op_num_threads = single.inter_op_num_threads = 1
        single.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.sessions: dict[str, Any] = {}
        for name in NETWORKS:
            path = self.folder / f"{name}.onnx"
            if not path.exists():
                raise FileNotFoundError(f"folder: {path} does not exist (write it with 'fastervoxelpose export onnx')")
            try:
                self.sessions[name] = ort.InferenceSession(str(path), single if name == "height" else options,
                                                           providers=self.providers)
            except Exception as exc:  # onnxruntime's own types (InvalidProtobuf, Fail, ...), not a public base
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise ValueError(f"folder: {path}: not a readable ONNX model ({type(exc).__name__}: {first[:200]}); "
                                 "write the folder again with 'fastervoxelpose export onnx'") from None
        self._tables: OrderedDict[tuple, tuple[Any, Any, np.ndarray | None]] = OrderedDict()

    def adapt(self, space: Space | None = None, geometry: HeatmapGeometry | None = None,
              min_score: float | None = None, regrid: bool = False) -> "OnnxModel":
        """Points the model at another capture space / heatmap geometry / score threshold
        (:meth:`ModelConfig.adapted <fastervoxelpose.core.config.ModelConfig.adapted>`). Returns ``self``."""
        self.config = self.config.adapted(space, geometry, min_score, regrid)
        self._tables.clear()
        return self

    def _run(self, name: str, x: np.ndarray) -> list[np.ndarray]:
        inputs, _ = NETWORKS[name]
        return self.sessions[name].run(None, {inputs[0]: np.ascontiguousarray(x, dtype=np.float32)})

    def _geometry(self, rig: CameraRig) -> tuple[Any, Any, np.ndarray | None]:
        """The rig's core rig, sampling table and (with ``coverage_input``) coverage maps."""
        cfg = self.config
        key = (rig.packed().tobytes(), tuple(rig.image_sizes), cfg.space, cfg.heatmap_geometry.heatmap_size,
               cfg.heatmap_geometry.image_to_heatmap.tobytes(), cfg.aggregation)
        found = self._tables.get(key)
        if found is not None:
            self._tables.move_to_end(key)
            return found
        g = cfg.heatmap_geometry
        for i, cam in enumerate(rig):
            if cam.image_size is not None and tuple(cam.image_size) != tuple(g.image_size):
                raise ValueError(f"rig: camera {cam.name or i} has image size {cam.image_size}, the model's heatmap "
                                 f"geometry is for {g.image_size} (use adapt(geometry=...))")
        core_rig = kernels.Rig(rig.packed(), np.array([g.image_size] * len(rig), dtype=np.int64),
                             np.stack([g.image_to_heatmap] * len(rig)), g.heatmap_size)
        space = cfg.space
        table = kernels.SamplingTable(core_rig, space.size_mm, space.center_mm, space.voxels, cfg.aggregation,
                                    kernels.DEFAULT_MEMORY_LIMIT_BYTES)
        coverage = None
        if cfg.coverage_input:  # as VolumeBuilder.coverage: the volume of the image masks
            masks = kernels.Heatmaps(core_rig, image_masks([g] * len(rig)), True, kernels.DEFAULT_MEMORY_LIMIT_BYTES)
            coverage = coverage_maps(table.volume(masks)[0], len(rig))
        self._tables[key] = (core_rig, table, coverage)
        while len(self._tables) > _MAX_CACHED_TABLES:
            self._tables.popitem(last=False)
        return core_rig, table, coverage

    def _channel_last(self, heatmaps: Any, rig: CameraRig) -> np.ndarray:
        if not isinstance(rig, CameraRig):
            raise ValueError(f"rig: expected a CameraRig, got {type(rig).__name__}")
        hm = np.asarray(heatmaps)
        if not np.issubdtype(hm.dtype, np.floating):
            raise ValueError(f"heatmaps: expected floating-point values, got {hm.dtype}")
        j = self.config.num_joints
        w, h = self.config.heatmap_geometry.heatmap_size
        v = len(rig)
        expected = f"(B, V={v}, J={j}, H={h}, W={w}) or (B, V={v}, H={h}, W={w}, J={j})"
        if hm.ndim != 5 or hm.shape[0] < 1 or hm.shape[1] != v:
            raise ValueError(f"heatmaps: expected {expected}, got shape {hm.shape}")
        if hm.shape[2:] == (h, w, j):
            return np.ascontiguousarray(hm, dtype=np.float32)
        if hm.shape[2:] == (j, h, w):
            return np.ascontiguousarray(hm.transpose(0, 1, 3, 4, 2), dtype=np.float32)
        raise ValueError(f"heatmaps: expected {expected}, got shape {hm.shape}")

    def __call__(self, heatmaps: Any, rig: CameraRig, *,
                 proposal_gates: Sequence[ProposalGate | None] | None = None, keep_planes: bool = False
                 ) -> OnnxOutput:
        """Estimates the 3D poses of a batch of frames (numpy heatmaps, either layout);
        ``proposal_gates`` and ``keep_planes`` as :meth:`fastervoxelpose.models.FasterVoxelPose.forward`'s."""
        cfg = self.config
        hm = self._channel_last(heatmaps, rig)
        core_rig, table, coverage = self._geometry(rig)
        batch, k, j = hm.shape[0], cfg.max_people, cfg.num_joints
        space = cfg.space
        origin = np.asarray(space.origin_mm, np.float32)
        spacing = np.asarray(space.spacing_mm, np.float32)

        # Each frame's heatmaps are checked and prepared once, for all three kernels.
        frames = [kernels.Heatmaps(core_rig, hm[b], True, kernels.DEFAULT_MEMORY_LIMIT_BYTES) for b in range(batch)]
        bev = np.stack([table.bev(frame) for frame in frames])
        if coverage is not None:
            bev = np.concatenate([bev, np.broadcast_to(coverage, (batch, *coverage.shape))], axis=1)
        heat, size, offset = self._run("birds_eye", bev)
        cells, values, is_peak = top_k_peaks(heat, k)
        columns = np.stack([table.columns(frames[b], np.ascontiguousarray(cells[b])) for b in range(batch)])
        height_maps = self._run("height", columns.reshape(batch * k, j, -1))[0].reshape(batch, k, -1)
        z_bin, z_peak = height_from_heatmap(height_maps.reshape(batch * k, -1), cfg.height_refinement)
        xy_bin = proposal_xy(heat, cells, offset if cfg.offset_head else None, cfg.root_refinement)
        index = np.concatenate([xy_bin, z_bin.reshape(batch, k, 1)], axis=-1)
        roots = origin + index * spacing
        scores = proposal_scores(values, is_peak, z_peak.reshape(batch, k)).astype(np.float32)
        boxes = np.clip(_gather_cells(size, cells), 0.0, None)
        valid = is_peak & (scores > cfg.min_score)
        recovered = np.zeros_like(valid)
        if proposal_gates is not None:
            valid = apply_proposal_gates(proposal_gates, roots, valid)
            rec_roots, valid, rec_cells, recovered = recovered_proposals(
                proposal_gates, roots, valid, cells, space.origin_mm, space.spacing_mm, space.voxels)
            if recovered.any():  # the detector's own maps at the recovered roots
                more = recovered.shape[1] - k  # slots added for recovered roots without a free one
                roots = rec_roots.astype(roots.dtype)
                boxes = np.where(recovered[..., None], np.clip(_gather_cells(size, rec_cells), 0.0, None),
                                 np.concatenate([boxes, np.zeros((batch, more, 2), boxes.dtype)], axis=1))
                scores = np.where(recovered, _gather_cells(heat[:, None], rec_cells)[..., 0],
                                  np.concatenate([scores, np.full((batch, more), -np.inf, scores.dtype)], axis=1)
                                  ).astype(np.float32)
                height_maps = np.concatenate([height_maps, np.zeros((batch, more, height_maps.shape[-1]),
                                                                    height_maps.dtype)], axis=1)
                k += more
        boxes_mm = (boxes * np.float32(cfg.cube_size_mm)).astype(np.float32)

        poses = np.zeros((batch, k, j, 3), np.float32)
        plane_poses = np.zeros((batch, k, 3, j, 2), np.float32)
        plane_weights = np.zeros((batch, k, 3, j), np.float32)
        confidence = np.zeros((batch, k), np.float32)
        bounds = np.ascontiguousarray(space.bounds_mm) if cfg.clip_cubes_to_space else None
        planes: list[np.ndarray] = []
        origins: list[np.ndarray] = []
        owners: list[tuple[int, int]] = []
        plane_spacing: float | None = None
        kept: dict[str, Any] = {}
        if keep_planes:
            n = cfg.cube_voxels
            kept = {"person_planes": np.zeros((batch, k, 3, j, n, n), np.float32),
                    "cube_origins": np.zeros((batch, k, 3), np.float32)}
        for b in range(batch):
            idx = np.flatnonzero(valid[b])
            if len(idx) == 0:
                continue
            p, o, plane_spacing = kernels.person_planes(
                core_rig, frames[b], np.ascontiguousarray(roots[b, idx], np.float64),
                np.ascontiguousarray(boxes_mm[b, idx], np.float64), float(cfg.cube_size_mm), int(cfg.cube_voxels),
                cfg.aggregation, bounds, kernels.DEFAULT_MEMORY_LIMIT_BYTES)
            planes.append(p)
            origins.append(np.asarray(o, np.float32))
            owners.extend((b, int(i)) for i in idx)
        if planes:
            planes_a = np.concatenate(planes)  # (P, 3, J, N, N)
            origins_a = np.concatenate(origins)  # (P, 3)
            p_count, _, _, n, _ = planes_a.shape
            maps = self._run("plane", planes_a.reshape(3 * p_count, j, n, n))[0]
            idx2, peak = soft_argmax_2d(maps, cfg.beta)
            weights = self._run("weight", maps)[0].reshape(p_count, 3, j)
            idx2 = idx2.reshape(p_count, 3, j, 2)
            plane_origin = np.stack([origins_a[:, list(pair)] for pair in PLANE_AXES], axis=1)  # (P, 3, 2)
            coords = plane_origin[:, :, None, :] + idx2 * np.float32(plane_spacing)
            fused = fuse_planes(coords, weights)
            conf = peak.reshape(p_count, 3 * j).mean(-1)
            bi = np.array([o[0] for o in owners])
            ki = np.array([o[1] for o in owners])
            poses[bi, ki], plane_poses[bi, ki], plane_weights[bi, ki], confidence[bi, ki] = fused, coords, weights, conf
            if keep_planes:
                kept["person_planes"][bi, ki], kept["cube_origins"][bi, ki] = planes_a, origins_a
        if keep_planes:
            kept["cube_spacing_mm"] = None if plane_spacing is None else float(plane_spacing)
        return OnnxOutput(poses=poses, scores=scores, valid=valid, roots=roots.astype(np.float32), boxes=boxes_mm,
                          plane_poses=plane_poses, plane_weights=plane_weights, joint_confidence=confidence,
                          bev_heatmap=heat, height_heatmaps=height_maps, recovered=recovered, **kept)
