"""Reliability, bad files: truncated and corrupted rig files in every format, checkpoints with
wrong shapes or missing metadata, keypoint JSON with missing fields or wrong joint counts. Each
either loads (a corruption that leaves a valid file) or raises ``ValueError`` naming the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from fastervoxelpose import CameraRig, HeatmapGeometry, Space
from fastervoxelpose.io.checkpoints import load_checkpoint, read_checkpoint_metadata, save_checkpoint
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.io.keypoints import read_coco_keypoints, read_openpose_json
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.rigs.formats import (load_canonical, load_opencv_yaml, load_panoptic, load_pose2sim_toml,
                                         load_voxelpose_json, save_canonical, save_opencv_yaml, save_panoptic,
                                         save_pose2sim_toml, save_voxelpose_json)
from fastervoxelpose.training.checkpointing import load_training_checkpoint

from conftest import random_rig

CUTS = 24      # truncation points per file
FLIPS = 24     # single-byte corruptions per file


def _rig() -> CameraRig:
    return random_rig(np.random.default_rng(11), 3, np.array([0.0, 0.0, 900.0]), image_size=(640, 480))


def _variants(data: bytes, seed: int) -> list[tuple[str, bytes]]:
    """Truncations at evenly spread offsets and single-byte replacements at random offsets."""
    rng = np.random.default_rng(seed)
    out = [(f"cut@{n}", data[:n]) for n in np.linspace(0, len(data) - 1, CUTS).astype(int)]
    for pos in rng.integers(0, len(data), FLIPS):
        byte = bytes([int(rng.choice([0x00, 0x22, 0x5B, 0x7D, 0x2C, 0x3A, 0x41, 0xFF, 0x0A]))])
        out.append((f"byte@{pos}={byte!r}", data[:pos] + byte + data[pos + 1:]))
    return out


def _check_loader(path: Path, variants: list[tuple[str, bytes]], load: Callable[[], CameraRig], n: int) -> dict:
    counts = {"loaded": 0, "named_error": 0}
    for label, data in variants:
        path.write_bytes(data)
        try:
            rig = load()
        except ValueError as exc:
            assert str(path) in str(exc) or path.name in str(exc), (label, str(exc))
            counts["named_error"] += 1
            continue
        assert isinstance(rig, CameraRig) and len(rig) <= n, label
        counts["loaded"] += 1
    return counts


FORMATS = {
    "canonical": (".json", save_canonical, load_canonical),
    "panoptic": (".json", save_panoptic, lambda p, rig: load_panoptic(p, rig.names)),
    "voxelpose": (".json", save_voxelpose_json, lambda p, rig: load_voxelpose_json(p, image_size=(640, 480))),
    "pose2sim": (".toml", save_pose2sim_toml, lambda p, rig: load_pose2sim_toml(p)),
}


@pytest.mark.parametrize("name", list(FORMATS))
def test_truncated_or_corrupted_rig_files_load_or_name_the_file(tmp_path, name):
    suffix, save, load = FORMATS[name]
    rig = _rig()
    if name == "pose2sim":
        rig = CameraRig(tuple(type(c)(c.R, c.centre, c.fx, c.fy, c.cx, c.cy, np.r_[c.dist[:4], 0.0], c.image_size,
                                      c.name) for c in rig))
    path = tmp_path / f"rig{suffix}"
    save(rig, path)
    good = path.read_bytes()
    counts = _check_loader(path, _variants(good, 1), lambda: load(path, rig), len(rig))  # type: ignore[operator]
    assert counts["named_error"] >= CUTS - 2, counts  # almost every truncation is an error


def test_truncated_or_corrupted_opencv_yaml_names_the_file(tmp_path):
    rig = _rig()
    intri, extri = tmp_path / "intri.yml", tmp_path / "extri.yml"
    save_opencv_yaml(rig, intri, extri)
    for target in (intri, extri):
        good = target.read_bytes()
        _check_loader(target, _variants(good, 2), lambda: load_opencv_yaml(intri, extri), len(rig))
        target.write_bytes(good)


@pytest.mark.parametrize("field", ["R", "centre_mm", "fx", "fy", "cx", "cy", "dist_k1_k2_p1_p2_k3"])
def test_a_rig_file_missing_a_field_names_the_file_and_field(tmp_path, field):
    path = tmp_path / "rig.json"
    save_canonical(_rig(), path)
    doc = json.loads(path.read_text())
    del doc["cameras"][1][field]
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=rf"rig\.json: cameras\[1\] lacks field '{field}'"):
        load_canonical(path)
    doc = json.loads(path.read_text())
    doc["cameras"][1][field] = "oops" if field != "dist_k1_k2_p1_p2_k3" else [1, "x"]
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"rig\.json: cameras\[1\]"):
        load_canonical(path)
    doc["cameras"][1][field] = None
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"rig\.json: cameras\[1\]"):
        load_canonical(path)


# --- checkpoints ---------------------------------------------------------------------------------
def _tiny_model() -> FasterVoxelPose:
    torch.manual_seed(0)
    return FasterVoxelPose(ModelConfig(space=Space((3000.0, 3000.0, 2000.0), (0.0, 0.0, 900.0), (8, 8, 4)),
                                       heatmap_geometry=HeatmapGeometry.resize((640, 480), (12, 10)), num_joints=3,
                                       skeleton="toy3", root_joints=(0,), cube_voxels=4, max_people=2))


def test_truncated_or_corrupted_checkpoints_name_the_file(tmp_path):
    path = tmp_path / "model.safetensors"
    save_checkpoint(_tiny_model(), path)
    good = path.read_bytes()
    header = int.from_bytes(good[:8], "little") + 8
    rng = np.random.default_rng(3)
    variants = [(f"cut@{n}", good[:n]) for n in np.linspace(0, len(good) - 1, CUTS).astype(int)]
    for pos in rng.integers(0, header, FLIPS):  # the JSON header: structure, shapes, offsets, metadata
        variants.append((f"byte@{pos}", good[:pos] + b"\x7f" + good[pos + 1:]))
    loaded = 0
    for label, data in variants:
        path.write_bytes(data)
        try:
            model = load_checkpoint(path)
        except ValueError as exc:
            assert str(path) in str(exc), (label, str(exc))
            continue
        loaded += 1
        assert isinstance(model, FasterVoxelPose), label
    assert loaded <= 4


def test_checkpoints_with_wrong_shapes_or_missing_metadata_name_the_file_and_field(tmp_path):
    model = _tiny_model()
    path = tmp_path / "model.safetensors"
    save_checkpoint(model, path)
    meta = {"fastervoxelpose": json.dumps(read_checkpoint_metadata(path))}
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    key = next(k for k, v in state.items() if v.ndim == 4)

    save_file(state, str(path))  # no metadata at all
    with pytest.raises(ValueError, match=r"model\.safetensors is not a fastervoxelpose checkpoint"):
        load_checkpoint(path)
    save_file(state, str(path), metadata={"fastervoxelpose": "{not json"})
    with pytest.raises(ValueError, match=r"model\.safetensors.*metadata.*not valid JSON"):
        load_checkpoint(path)
    doc = json.loads(meta["fastervoxelpose"])
    del doc["config"]["space"]
    save_file(state, str(path), metadata={"fastervoxelpose": json.dumps(doc)})
    with pytest.raises(ValueError, match=r"model\.safetensors.*config.*space"):
        load_checkpoint(path)
    doc = json.loads(meta["fastervoxelpose"])
    doc["config"]["num_joints"] = 5
    save_file(state, str(path), metadata={"fastervoxelpose": json.dumps(doc)})
    with pytest.raises(ValueError, match=r"model\.safetensors.*shape"):
        load_checkpoint(path)
    wrong = dict(state)
    wrong[key] = torch.zeros(tuple(s + 1 for s in state[key].shape))
    save_file(wrong, str(path), metadata=meta)
    with pytest.raises(ValueError, match=rf"model\.safetensors: tensor '{key}' has shape .* expected"):
        load_checkpoint(path)
    missing = {k: v for k, v in state.items() if k != key}
    save_file(missing, str(path), metadata=meta)
    with pytest.raises(ValueError, match=rf"model\.safetensors: missing tensors \['{key}'\]"):
        load_checkpoint(path)
    extra = {**state, "stray.weight": torch.zeros(2)}
    save_file(extra, str(path), metadata=meta)
    with pytest.raises(ValueError, match=r"model\.safetensors: unexpected tensors \['stray\.weight'\]"):
        load_checkpoint(path)
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"model\.safetensors"):
        load_checkpoint(path)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "absent.safetensors")


def test_training_checkpoint_with_bad_meta_or_optimizer_names_the_folder(tmp_path):
    model = _tiny_model()
    opt = {"all": torch.optim.Adam(model.parameters())}
    folder = tmp_path / "step-00000004"
    folder.mkdir()
    save_checkpoint(model, folder / "model.safetensors")
    torch.save({"optimizers": {"all": opt["all"].state_dict()}, "torch_rng": torch.get_rng_state()},
               folder / "optimizer.pt")
    (folder / "meta.json").write_text('{"step": 4')
    with pytest.raises(ValueError, match=r"step-00000004: unreadable checkpoint meta\.json"):
        load_training_checkpoint(folder, model, opt)
    (folder / "meta.json").write_text('{"step": 4}')
    assert load_training_checkpoint(folder, model, opt)["step"] == 4
    (folder / "optimizer.pt").write_bytes((folder / "optimizer.pt").read_bytes()[:100])
    with pytest.raises(ValueError, match=r"step-00000004.*optimizer\.pt"):
        load_training_checkpoint(folder, model, opt)


# --- keypoint JSON -------------------------------------------------------------------------------
def test_openpose_json_missing_fields_wrong_counts_and_truncation_name_the_file(tmp_path):
    path = tmp_path / "cam0_000012_keypoints.json"
    person = {"pose_keypoints_2d": np.arange(75.0).tolist()}
    cases = {
        '{"version": 1.3}': r"lacks field 'people'",
        json.dumps({"people": [person, {"face": []}]}): r"people\[1\] lacks field 'pose_keypoints_2d'",
        json.dumps({"people": [{"pose_keypoints_2d": list(range(72))}]}): r"people\[0\]\.pose_keypoints_2d.*75",
        json.dumps({"people": [{"pose_keypoints_2d": list(range(74))}]}): r"people\[0\]\.pose_keypoints_2d",
        json.dumps({"people": [{"pose_keypoints_2d": ["a"] * 75}]}): r"people\[0\]\.pose_keypoints_2d",
        json.dumps({"people": [{"pose_keypoints_2d": None}]}): r"people\[0\]\.pose_keypoints_2d",
        json.dumps({"people": {"0": person}}): r"people",
        json.dumps({"people": [5]}): r"people\[0\]",
        json.dumps([1, 2]): r"lacks field 'people'",
    }
    for text, message in cases.items():
        path.write_text(text)
        with pytest.raises(ValueError, match=rf"cam0_000012_keypoints\.json: .*{message}"):
            read_openpose_json(path)
    good = json.dumps({"people": [person, person]}).encode()
    named = 0
    for label, data in _variants(good, 4):
        path.write_bytes(data)
        try:
            out = read_openpose_json(path)
        except ValueError as exc:
            assert path.name in str(exc), (label, str(exc))
            named += 1
            continue
        assert out.shape[1:] == (25, 3), label
    assert named >= CUTS - 1


def test_coco_json_missing_fields_wrong_counts_and_truncation_name_the_file(tmp_path):
    path = tmp_path / "det.json"
    ann = {"image_id": 1, "keypoints": np.arange(51.0).tolist()}
    cases = {
        json.dumps({"images": []}): r"lacks field 'annotations'",
        json.dumps({"annotations": [ann, {"keypoints": ann["keypoints"]}]}): r"annotations\[1\] lacks field 'image_id'",
        json.dumps({"annotations": [{"image_id": 1, "keypoints": list(range(50))}]}): r"annotations\[0\]\.keypoints",
        json.dumps({"annotations": [ann, {"image_id": 1, "keypoints": list(range(54))}]}):
            r"annotations\[1\]\.keypoints.*17 joints",
        json.dumps({"annotations": [ann, 7]}): r"annotations\[1\]",
        json.dumps({"annotations": 3}): r"expected a list of annotations",
    }
    for text, message in cases.items():
        path.write_text(text)
        with pytest.raises(ValueError, match=rf"det\.json: .*{message}"):
            read_coco_keypoints(path)
    good = json.dumps({"annotations": [ann, {**ann, "image_id": 2}]}).encode()
    for label, data in _variants(good, 5):
        path.write_bytes(data)
        try:
            out = read_coco_keypoints(path)
        except ValueError as exc:
            assert path.name in str(exc), (label, str(exc))
            continue
        assert all(v.shape[1:] == (17, 3) for v in out.values()), label
