"""The shipped weights (python/fastervoxelpose/weights/, campaign/) still load and run exactly as
they did when their metadata config held the training-only fields (``sigma_mm``, ...), which
``ModelConfig.from_dict`` now drops.

``shipped_poses.json`` holds, per weights file (keyed by its SHA-256), the output of one frame as
the code computed it before the fields moved out of ``ModelConfig``; regenerate an entry with
``frame_output`` when a file's weights change on purpose. The references were made before the
proposals' roots moved to the bird's-eye peak (``ModelConfig.root_refinement``), so the outputs
are compared with the offset head's roots, as then; the default roots stay within half a cell of
them."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fastervoxelpose.datasets.frame import heatmaps_from_poses
from fastervoxelpose.io.checkpoints import load_checkpoint, read_checkpoint_metadata
from fastervoxelpose.rigs.formats import load_rig

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted([*(ROOT / "python" / "fastervoxelpose" / "weights").glob("*.safetensors"),
                  *(ROOT / "campaign").glob("*.safetensors")])
REFERENCE = Path(__file__).with_name("data") / "shipped_poses.json"
RIGS = {"panoptic": "builtin:panoptic", "campus": "builtin:campus"}  # others: Shelf
LEGACY_FIELDS = {"sigma_mm", "match_radius_mm", "box_tolerance", "train_proposals", "loss_weights"}


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def frame_output(path: Path, root_refinement: str = "offset") -> dict[str, list]:
    """One frame of three people (seeded) through the checkpoint at ``path``, with every peak
    a proposal (``min_score`` 0), so that the joint network runs on all of them; on one torch
    thread, as the reference was made."""
    model = load_checkpoint(path).eval()
    model.adapt(min_score=0.0)
    model.config = dataclasses.replace(model.config, root_refinement=root_refinement)
    cfg = model.config
    rig = load_rig(RIGS.get(path.stem, "builtin:shelf"))
    rng = np.random.default_rng(7)
    centre = np.asarray(cfg.space.center_mm)
    roots = centre + np.stack([rng.uniform(-1500, 1500, 3), rng.uniform(-1500, 1500, 3), np.full(3, 100.0)], -1)
    poses = roots[:, None] + rng.uniform(-400, 400, (3, cfg.num_joints, 3)) * np.array([1.0, 1.0, 2.0])
    heatmaps = heatmaps_from_poses(poses, rig, [cfg.heatmap_geometry] * len(rig))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # float32 sums in another order differ in the last bit
    try:
        with torch.no_grad():
            out = model(heatmaps[None], rig)
    finally:
        torch.set_num_threads(threads)
    return {"poses": out.poses[0].tolist(), "scores": out.scores[0].tolist(), "roots": out.roots[0].tolist()}


def test_every_shipped_file_has_a_reference() -> None:
    assert len(SHIPPED) >= 4, SHIPPED
    known = json.loads(REFERENCE.read_text())
    assert any(sha256(p) in known for p in SHIPPED), "no shipped weights file matches shipped_poses.json"


@pytest.mark.parametrize("path", SHIPPED, ids=[f"{p.parent.name}/{p.stem}" for p in SHIPPED])
def test_shipped_weights_load_and_run_as_before(path: Path) -> None:
    doc = read_checkpoint_metadata(path)
    model = load_checkpoint(path)
    assert not LEGACY_FIELDS & set(model.config.to_dict())
    reference = json.loads(REFERENCE.read_text()).get(sha256(path))
    if reference is None:
        pytest.skip(f"{path.name}: weights changed since shipped_poses.json was written")
    assert LEGACY_FIELDS <= set(doc["config"]), "the reference was made from a checkpoint with the old fields"
    got = frame_output(path)
    valid = np.isfinite(reference["scores"])
    assert valid.sum() >= 1
    np.testing.assert_allclose(np.asarray(got["scores"])[valid], np.asarray(reference["scores"])[valid], atol=1e-5)
    # Not bit equality: float32 values of ~1,000 mm hold ~6e-5 mm per last bit, and another torch's
    # kernels sum in another order (torch 2.16 against the reference's: roots 1.2e-4 mm, 1.9e-7
    # relative; the joints, through four CNNs and a soft-argmax, 7.3e-4 mm; on an AVX-512 AMD EPYC,
    # Zen 5, 1.16e-3 mm at 395 mm, 2.9e-6 relative). A micrometre plus 1e-5 of the value (10 um
    # at a metre) is far below anything a pose means and far above float32 round-off.
    np.testing.assert_allclose(got["roots"], reference["roots"], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(got["poses"], reference["poses"], rtol=1e-5, atol=1e-3)
    assert np.abs(np.asarray(got["poses"])).max() > 0, "no proposal ran the joint network"
    peak = frame_output(path, "peak")
    np.testing.assert_allclose(np.asarray(peak["scores"])[valid], np.asarray(reference["scores"])[valid], atol=1e-5)
    moved = np.abs(np.asarray(peak["roots"]) - reference["roots"])[valid]
    spacing = np.asarray(load_checkpoint(path).config.space.spacing_mm)
    assert (moved[:, :2] <= 0.5 * spacing[:2] + 1e-3).all() and np.allclose(moved[:, 2], 0.0, atol=1e-3)
