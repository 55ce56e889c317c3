"""``fastervoxelpose infer --backend onnx``: the same JSONL as ``--backend torch`` on the real
Pose2Sim rig and OpenPose folders (poses, scores, people, track ids), from an ``export onnx``
folder or exported for the run, pictures included; and the errors that name the argument."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")

from conftest import data_path, small_panoptic_checkpoint  # noqa: E402
from fastervoxelpose.io.checkpoints import save_checkpoint  # noqa: E402
from fastervoxelpose.cli import main  # noqa: E402
from fastervoxelpose.core.config import ModelConfig  # noqa: E402
from fastervoxelpose.io.results import read_jsonl
from fastervoxelpose.models import FasterVoxelPose  # noqa: E402

P2S = ("pose2sim_balancing",)
P2S_POSE = P2S + ("S00_P00_SingleParticipant", "S00_P00_T01_BalancingTrial", "pose")
P2S_CALIB = P2S + ("S00_Calibration", "Calib_qualisys.toml")
#: The output parity of tests/runtime/test_onnx.py, which infer inherits (it adds no arithmetic, only
#: sorting by score and the tracker): world mm within 1e-4 relative, |a - b| <= 1e-4 max(|a|, 1 mm)
#: (float32 resolves ~5e-4 mm at the 4-8 m of these coordinates, so a few float32 steps of the
#: two runtimes' different summation orders must pass), scores within 1e-4 absolute.
RTOL_MM, ATOL = 1e-4, 1e-4
#: The JSONL rounds joints to 0.1 mm and scores to 1e-4: a value near a rounding boundary may
#: land one step apart.
JSONL_MM, JSONL_SCORE = 0.1 + 1e-6, 1e-4 + ATOL + 1e-9


@pytest.fixture(scope="module")
def model_path(tmp_path_factory) -> Path:
    """The small untrained Shelf-space COCO-17 model of tests/cli/test_cli_infer.py."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "small.safetensors"
    save_checkpoint(FasterVoxelPose(ModelConfig.shelf(cube_voxels=16, max_people=4)), path)
    return path


@pytest.fixture(scope="module")
def export_dir(model_path) -> Path:
    out = model_path.parent / "small_onnx"
    assert main(["export", "onnx", "--model", str(model_path), "--out", str(out)]) == 0
    return out


def infer(out: Path, *extra: str, frames: int = 4) -> list[str]:
    """``infer`` argv on the real Pose2Sim data, every slot reported (``--min-score -1``: the
    joint path runs on all four), ids from the first frame."""
    return ["infer", "--rig", str(data_path(*P2S_CALIB)), "--keypoints", str(data_path(*P2S_POSE)),
            "--skeleton", "body25b", "--out", str(out), "--first", "40", "--max-frames", str(frames),
            "--min-score", "-1", "--refine", "none", "--track-min-hits", "1", "--no-progress", "--threads", "1", *extra]


def assert_same_jsonl(a: list[dict], b: list[dict]) -> None:
    assert [d["frame"] for d in a] == [d["frame"] for d in b]
    for fa, fb in zip(a, b):
        assert [p["id"] for p in fa["people"]] == [p["id"] for p in fb["people"]]
        for pa, pb in zip(fa["people"], fb["people"]):
            assert pa["skeleton"] == pb["skeleton"] and set(pa) == set(pb)
            assert abs(pa["score"] - pb["score"]) <= JSONL_SCORE
            assert np.abs(np.subtract(pa["joints"], pb["joints"])).max() <= JSONL_MM


def test_onnx_backend_writes_what_torch_writes(tmp_path, model_path, export_dir, capsys):
    runs = {}
    for backend, extra in (("torch", ()), ("onnx", ("--onnx", str(export_dir)))):
        out = tmp_path / f"{backend}.jsonl"
        assert main(infer(out, "--model", str(model_path), "--backend", backend, "--npz",
                          str(tmp_path / f"{backend}.npz"), *extra)) == 0
        runs[backend] = (read_jsonl(out), np.load(tmp_path / f"{backend}.npz"), capsys.readouterr().out)
    (jt, zt, _), (jo, zo, text) = runs["torch"], runs["onnx"]
    assert f"model: ONNX export {export_dir} (onnxruntime" in text and "4 frames, 16 people" in text
    assert [len(d["people"]) for d in jo] == [4, 4, 4, 4]
    assert_same_jsonl(jt, jo)
    assert zo["ids"].tolist() == zt["ids"].tolist() and (zo["ids"] >= 0).all()
    assert zo["frames"].tolist() == zt["frames"].tolist() == [40, 41, 42, 43]
    a, b = zt["poses"], zo["poses"]
    assert np.isfinite(a).all() and np.all(np.abs(a - b) <= RTOL_MM * np.maximum(np.abs(a), 1.0)), \
        float(np.abs(a - b).max())
    np.testing.assert_allclose(zo["scores"], zt["scores"], rtol=0, atol=ATOL)


def test_onnx_without_export_folder_exports_once_into_the_cache(tmp_path, model_path, export_dir, capsys,
                                                                monkeypatch):
    """Without --onnx, --model is exported once into the export cache (keyed by the weights): the
    same poses as from the export folder; the next run finds it; nothing half-written is left."""
    import torch

    from fastervoxelpose.io.checkpoints import load_checkpoint, save_checkpoint

    monkeypatch.setenv("FASTERVOXELPOSE_CACHE", str(tmp_path / "cache"))
    ref, out = tmp_path / "ref.jsonl", tmp_path / "auto.jsonl"
    assert main(infer(ref, "--backend", "onnx", "--onnx", str(export_dir), frames=2)) == 0
    capsys.readouterr()
    assert main(infer(out, "--backend", "onnx", "--model", str(model_path), frames=2)) == 0
    assert "onnx: exported " in capsys.readouterr().out
    assert read_jsonl(out) == read_jsonl(ref)
    assert main(infer(out, "--backend", "onnx", "--model", str(model_path), frames=2)) == 0
    assert "onnx: the cached export " in capsys.readouterr().out
    exports = sorted((tmp_path / "cache" / "onnx").iterdir())
    assert len(exports) == 1 and (exports[0] / "config.json").exists(), exports
    # other weights, another export (never a stale one)
    other = load_checkpoint(model_path)
    with torch.no_grad():
        next(other.parameters()).add_(0.01)
    save_checkpoint(other, tmp_path / "other.safetensors")
    assert main(infer(out, "--backend", "onnx", "--model", str(tmp_path / "other.safetensors"), frames=1)) == 0
    assert "onnx: exported " in capsys.readouterr().out
    assert len(list((tmp_path / "cache" / "onnx").iterdir())) == 2


def test_auto_backend_says_what_it_chose_and_why(tmp_path, model_path, capsys, monkeypatch):
    from fastervoxelpose.runtime.backend import choose_backend

    monkeypatch.setenv("FASTERVOXELPOSE_CACHE", str(tmp_path / "cache"))
    assert main(infer(tmp_path / "a.jsonl", "--model", str(model_path), frames=1)) == 0
    choice = choose_backend("cpu")
    assert f"backend: {'onnxruntime' if choice.backend == 'onnx' else 'torch'}" in capsys.readouterr().out
    assert choose_backend("cpu", {"avx2", "amx_bf16"}).backend == "torch" and choose_backend("cpu", {"amx_bf16"}).bf16
    # AVX-512 BF16 without AMX (Zen 5): onnxruntime fp32 where installed, else torch bf16
    zen5 = choose_backend("cpu", {"avx512_bf16"}, onnxruntime_installed=True)
    assert (zen5.backend, zen5.bf16) == ("onnx", False) and "AVX-512 BF16 but no AMX" in zen5.reason
    zen5 = choose_backend("cpu", {"avx512_bf16"}, onnxruntime_installed=False)
    assert (zen5.backend, zen5.bf16) == ("torch", True)
    assert choose_backend("cpu", {"avx2"}, onnxruntime_installed=True).backend == "onnx"
    assert choose_backend("cpu", {"avx2"}, onnxruntime_installed=False).backend == "torch"
    assert not choose_backend("cuda:0").bf16 and choose_backend("cuda:0").backend == "torch"
    # an AMX CPU: torch with bf16 CNNs
    from fastervoxelpose.cli import infer as infer_cli
    from fastervoxelpose.runtime.backend import BackendChoice

    monkeypatch.setattr(infer_cli, "choose_backend", lambda device: BackendChoice("torch", True, "an AMX CPU"))
    assert main(infer(tmp_path / "b.jsonl", "--model", str(model_path), frames=1)) == 0
    text = capsys.readouterr().out
    assert "backend: torch (bf16 CNNs), chosen for this machine: an AMX CPU" in text and ", bf16 CNNs" in text


def test_onnx_backend_pictures(tmp_path, export_dir):
    pytest.importorskip("matplotlib")
    assert main(infer(tmp_path / "p.jsonl", "--backend", "onnx", "--onnx", str(export_dir), "--pictures",
                      str(tmp_path / "pics"), frames=1)) == 0
    assert sorted(p.name for p in (tmp_path / "pics").iterdir()) == [
        "frame_000040_3d.png", "frame_000040_bev.png", "frame_000040_planes.png", "frame_000040_views.png"]


def error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    return capsys.readouterr().err


def test_errors_name_the_argument(tmp_path, model_path, export_dir, capsys, monkeypatch):
    out = tmp_path / "x.jsonl"
    err = error(capsys, infer(out, "--backend", "onnx", "--onnx", str(tmp_path / "nope")))
    assert "--onnx: expected a folder written by 'fastervoxelpose export onnx'" in err and "does not exist" in err
    (tmp_path / "half").mkdir()
    shutil.copy(export_dir / "birds_eye.onnx", tmp_path / "half")
    err = error(capsys, infer(out, "--backend", "onnx", "--onnx", str(tmp_path / "half")))
    assert "is not a 'fastervoxelpose export onnx' folder" in err
    assert "lacks ['config.json', 'height.onnx', 'plane.onnx', 'weight.onnx']" in err
    err = error(capsys, infer(out, "--backend", "torch", "--onnx", str(export_dir)))
    assert "--onnx: only read with --backend onnx, got --backend torch" in err
    assert main(infer(tmp_path / "ok.jsonl", "--onnx", str(export_dir), frames=1)) == 0  # auto: --onnx means onnx
    assert "backend: onnxruntime, chosen for this machine: --onnx given" in capsys.readouterr().out

    # an export of another model (Panoptic: 15 joints) than --model (COCO-17)
    other = tmp_path / "other"
    shutil.copytree(export_dir, other)
    cfg = ModelConfig.panoptic(cube_voxels=16, max_people=4)
    (other / "config.json").write_text(json.dumps(cfg.to_dict()))
    err = error(capsys, infer(out, "--backend", "onnx", "--onnx", str(other), "--model", str(model_path)))
    assert f"--onnx: {other} was exported from another model than {str(model_path)!r} (--model)" in err
    assert "num_joints 17 (--model) vs 15 (--onnx)" in err and "skeleton 'coco17' (--model) vs 'panoptic15'" in err
    (other / "config.json").write_text("{\"num_joints\": 17}")
    assert "does not describe a model" in error(capsys, infer(out, "--backend", "onnx", "--onnx", str(other)))

    err = error(capsys, infer(out, "--backend", "onnx", "--onnx", str(export_dir), "--device", "mps"))
    assert "--device: with the ONNX backend expected cpu, cuda or cuda:N, got 'mps'" in err
    import onnxruntime as ort
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        err = error(capsys, infer(out, "--backend", "onnx", "--onnx", str(export_dir), "--device", "cuda"))
        assert "--device: cuda with the ONNX backend needs onnxruntime's CUDAExecutionProvider" in err
        assert "pip install onnxruntime-gpu" in err

    config = tmp_path / "infer.yaml"
    config.write_text("backend: tensorrt\n")
    err = error(capsys, infer(out, "--config", str(config)))
    assert "infer.yaml: backend: expected one of ['auto', 'torch', 'onnx'], got 'tensorrt'" in err

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "onnxruntime" else real_find_spec(name, *a))
    for extra in (("--onnx", str(export_dir)), ("--model", str(model_path))):
        err = error(capsys, infer(out, "--backend", "onnx", *extra))
        assert "--backend onnx: needs onnxruntime, which is not installed (pip install onnxruntime" in err
    assert not out.exists()


def test_onnx_backend_on_images_through_the_backbone(tmp_path, capsys):
    """--images: the real Panoptic HD frames through one PoseResNet-50 (saved, so that both runs
    use the same weights) into either backend: the same people and poses."""
    from fastervoxelpose.models.backbone import PoseResNet

    root = data_path("panoptic", "hd_frames_160422")
    model = small_panoptic_checkpoint(tmp_path / "pan.safetensors")
    torch.save(PoseResNet(num_joints=15).state_dict(), tmp_path / "backbone.pth")
    docs = {}
    for backend in ("torch", "onnx"):
        out = tmp_path / f"{backend}.jsonl"
        assert main(["infer", "--rig", str(root / "camera_parameters.json"), "--rig-cameras", "00_03", "00_06",
                     "00_12", "00_13", "00_23", "--images", str(root), "--backbone", str(tmp_path / "backbone.pth"),
                     "--model", str(model), "--out", str(out), "--max-frames", "1", "--min-score", "-1",
                     "--refine", "none",
                     "--no-progress", "--threads", "1", "--backend", backend]) == 0
        docs[backend] = read_jsonl(out)
    capsys.readouterr()
    assert [len(d["people"]) for d in docs["onnx"]] == [2]
    assert_same_jsonl(docs["torch"], docs["onnx"])


def test_onnx_and_torch_give_the_same_refined_poses(tmp_path):
    """The shipped universal model on the real Pose2Sim trial, refined (the default): both backends
    give the same verified people and the same re-triangulated joints and confidences."""
    from fastervoxelpose.runtime.zoo import available_models

    if "universal" not in available_models():
        pytest.skip("the shipped 'universal' model is not installed")
    docs = {}
    for backend in ("torch", "onnx"):
        out = tmp_path / f"{backend}.jsonl"
        assert main(["infer", "--rig", str(data_path(*P2S_CALIB)), "--keypoints", str(data_path(*P2S_POSE)),
                     "--skeleton", "body25b", "--model", "universal", "--space-center", "-900", "0", "800",
                     "--space-size", "6000", "6000", "2000", "--out", str(out), "--first", "40", "--max-frames", "3",
                     "--track-min-hits", "1", "--no-progress", "--threads", "1", "--backend", backend]) == 0
        docs[backend] = read_jsonl(out)
    for a, b in zip(docs["torch"], docs["onnx"], strict=True):
        assert 1 <= len(a["people"]) == len(b["people"]) <= 2
        for p, q in zip(a["people"], b["people"]):
            assert p["confidence"] == q["confidence"] or np.allclose(
                [c[1] or 0 for c in p["confidence"]], [c[1] or 0 for c in q["confidence"]], atol=0.02)
            assert [c[0] for c in p["confidence"]] == [c[0] for c in q["confidence"]]
            assert sum(c[0] >= 2 for c in p["confidence"]) >= 10, "most joints re-triangulated"
            np.testing.assert_allclose(p["joints"], q["joints"], atol=JSONL_MM + 0.05)
