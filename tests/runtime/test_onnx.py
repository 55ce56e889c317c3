"""ONNX export and the onnxruntime backend: outputs equal to the torch model's, no torch imported
at inference (checked in a subprocess that refuses ``import torch``), dynamic axes, the CLI and
the benchmark."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")

from conftest import Recovering  # noqa: E402
from fastervoxelpose.io.checkpoints import save_checkpoint  # noqa: E402
from fastervoxelpose.cli import main  # noqa: E402
from fastervoxelpose.core.config import TRAINING_ONLY_KEYS, ModelConfig  # noqa: E402
from fastervoxelpose.runtime.export import export_onnx  # noqa: E402
from fastervoxelpose.core.geometry import HeatmapGeometry  # noqa: E402
from fastervoxelpose.models import FasterVoxelPose  # noqa: E402
from fastervoxelpose.runtime.onnx import OnnxModel
from fastervoxelpose.bench.onnx import benchmark  # noqa: E402
from fastervoxelpose.core.space import Space  # noqa: E402
from fastervoxelpose.datasets.synthetic import HeatmapSynthesizer, PlacementRules, SceneGenerator  # noqa: E402
from fastervoxelpose.rigs.formats import load_rig
from fastervoxelpose.training.data import standing_coco17  # noqa: E402
from fastervoxelpose.runtime.zoo import available_models, load_model  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
#: Tolerance: poses, roots and boxes are world millimetres (|x| up to ~5000 mm, where float32's
#: own spacing is ~5e-4 mm), so they are compared relatively, |a - b| <= 1e-4 x max(|a|, 1 mm);
#: scores, fusion weights and confidences (in [0, 1]) absolutely, |a - b| <= 1e-4.
RTOL_MM, ATOL = 1e-4, 1e-4


def small_model(seed: int = 0, coverage_input: bool = False) -> FasterVoxelPose:
    torch.manual_seed(seed)
    cfg = ModelConfig(space=Space((4000.0, 4000.0, 2000.0), (450.0, -320.0, 800.0), (16, 16, 8)),
                      heatmap_geometry=HeatmapGeometry.letterbox((1032, 776), (200, 152), (50, 38)),
                      num_joints=17, skeleton="coco17", root_joints=(11, 12), cube_voxels=8, max_people=4,
                      min_score=-1e30,  # every peak is a person: the joint path runs on all
                      coverage_input=coverage_input)
    model = FasterVoxelPose(cfg)
    # BN statistics that differ from the (0, 1) defaults, so that the export must carry them
    for module in model.modules():
        if isinstance(module, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            module.running_mean.uniform_(-0.1, 0.1)
            module.running_var.uniform_(0.5, 1.5)
    return model.eval()


def scene_heatmaps(model: FasterVoxelPose, rig, count: int, seed: int = 1) -> np.ndarray:
    gen = SceneGenerator(standing_coco17(), rig, model.config.space, rules=PlacementRules(max_people=3), seed=seed)
    synth = HeatmapSynthesizer(rig, [model.config.heatmap_geometry] * len(rig), sigma=1.5)
    return np.stack([synth.render(gen.scene(i)) for i in range(count)]).astype(np.float32)


def assert_outputs_match(ref, got) -> None:
    valid = ref.valid.numpy()
    assert np.array_equal(valid, got.valid) and valid.any()
    for key in ("poses", "roots", "boxes", "plane_poses"):
        a, b = getattr(ref, key).numpy()[valid], getattr(got, key)[valid]
        assert np.all(np.abs(a - b) <= RTOL_MM * np.maximum(np.abs(a), 1.0)), (key, float(np.abs(a - b).max()))
    for key in ("scores", "plane_weights", "joint_confidence"):
        np.testing.assert_allclose(getattr(got, key)[valid], getattr(ref, key).numpy()[valid], rtol=0, atol=ATOL,
                                   err_msg=key)
    np.testing.assert_allclose(got.bev_heatmap, ref.bev_heatmap.numpy(), rtol=0, atol=ATOL)


def test_export_matches_torch_and_has_dynamic_axes(tmp_path):
    model = small_model()
    rig = load_rig("builtin:shelf")
    paths = export_onnx(model, tmp_path / "onnx")
    assert sorted(p.name for p in paths) == ["birds_eye.onnx", "config.json", "height.onnx", "plane.onnx",
                                             "weight.onnx"]
    onnx_model = OnnxModel(tmp_path / "onnx", threads=1)
    assert onnx_model.config == model.config
    # no pool thread spins on after a run, on the cores the rest of the frame needs
    for name, session in OnnxModel(tmp_path / "onnx", threads=2).sessions.items():
        options = session.get_session_options()
        assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
        # the height network's ten columns a frame run on one thread; the others on the budget
        assert options.intra_op_num_threads == (1 if name == "height" else 2)
    hm = scene_heatmaps(model, rig, 3)
    with torch.no_grad():
        ref = model(torch.from_numpy(hm), rig)
    assert_outputs_match(ref, onnx_model(hm, rig))
    # channel-first input, and another capture space (a bigger bird's-eye grid) on the same files
    assert_outputs_match(ref, onnx_model(np.ascontiguousarray(hm.transpose(0, 1, 4, 2, 3)), rig))
    bigger = Space((6000.0, 5000.0, 2000.0), (450.0, -320.0, 800.0), (24, 20, 8))
    onnx_model.adapt(space=bigger)
    model.config = onnx_model.config
    model._builders.clear()
    with torch.no_grad():
        ref = model(torch.from_numpy(hm), rig)
    got = onnx_model(hm, rig)
    assert got.bev_heatmap.shape == (3, 24, 20)
    assert_outputs_match(ref, got)


def test_coverage_input_model_matches_torch(tmp_path):
    model = small_model(coverage_input=True)
    rig = load_rig("builtin:shelf")
    export_onnx(model, tmp_path / "onnx")
    onnx_model = OnnxModel(tmp_path / "onnx", threads=1)
    assert onnx_model.config.coverage_input
    hm = scene_heatmaps(model, rig, 2)
    with torch.no_grad():
        ref = model(torch.from_numpy(hm), rig)
    assert_outputs_match(ref, onnx_model(hm, rig))


def test_recovered_proposals_match_torch(tmp_path):
    """A recovering gate's roots (:mod:`fastervoxelpose.refine.recovery`): every slot of the
    small model is taken, so both paths add slots, and they give the same outputs there."""
    model = small_model()
    rig = load_rig("builtin:shelf")
    export_onnx(model, tmp_path / "onnx")
    onnx_model = OnnxModel(tmp_path / "onnx", threads=1)
    hm = scene_heatmaps(model, rig, 2)
    gates = [Recovering(np.array([[900.0, -600.0, 950.0], [-300.0, 200.0, 900.0]])), None]
    with torch.no_grad():
        ref = model(torch.from_numpy(hm), rig, proposal_gates=gates)
    got = onnx_model(hm, rig, proposal_gates=gates)
    assert ref.recovered.numpy().sum() == 2 and np.array_equal(ref.recovered.numpy(), got.recovered)
    assert_outputs_match(ref, got)


def test_inference_imports_no_torch(tmp_path):
    """The backend runs in a process where ``import torch`` raises, and reproduces the torch
    model's poses saved by this (torch) process."""
    model = small_model(1)
    rig = load_rig("builtin:shelf")
    export_onnx(model, tmp_path / "onnx")
    rig.to_json(tmp_path / "rig.json")
    hm = scene_heatmaps(model, rig, 2, seed=4)
    with torch.no_grad():
        ref = model(torch.from_numpy(hm), rig)
    np.savez(tmp_path / "ref.npz", heatmaps=hm, poses=ref.poses.numpy(), valid=ref.valid.numpy(),
             scores=ref.scores.numpy())
    script = textwrap.dedent(f"""
        import sys
        class NoTorch:
            def find_spec(self, name, path=None, target=None):
                if name == "torch" or name.startswith("torch."):
                    raise ImportError("torch is blocked in this test")
                return None
        sys.meta_path.insert(0, NoTorch())
        import numpy as np
        from fastervoxelpose.core.cameras import CameraRig
        from fastervoxelpose.runtime.onnx import OnnxModel
        ref = np.load({str(tmp_path / 'ref.npz')!r})
        out = OnnxModel({str(tmp_path / 'onnx')!r}, threads=1)(ref["heatmaps"], CameraRig.from_json({str(tmp_path / 'rig.json')!r}))
        v = ref["valid"]
        assert np.array_equal(out.valid, v) and v.any()
        a, b = ref["poses"][v], out.poses[v]
        assert np.all(np.abs(a - b) <= {RTOL_MM} * np.maximum(np.abs(a), 1.0)), np.abs(a - b).max()
        assert np.abs(ref["scores"][v] - out.scores[v]).max() <= {ATOL}
        assert not any(m == "torch" or m.startswith("torch.") for m in sys.modules)
        print("ok", int(v.sum()))
    """)
    env = {"PYTHONPATH": str(REPO / "python"), "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.startswith("ok ")
    # and the guard works: the same process setup cannot import torch
    guard = script.split("import numpy")[0] + "import torch\n"
    assert subprocess.run([sys.executable, "-c", guard], capture_output=True, env=env, timeout=60).returncode != 0


@pytest.mark.skipif("shelf" not in available_models(), reason="the shipped 'shelf' model is not installed")
def test_shipped_model_through_the_cli_and_the_benchmark(tmp_path, capsys):
    assert main(["export", "onnx", "--model", "shelf", "--out", str(tmp_path / "shelf")]) == 0
    assert "weight.onnx" in capsys.readouterr().out
    model = load_model("shelf")
    rig = load_rig("builtin:shelf")
    hm = scene_heatmaps(model, rig, 1, seed=2)
    result = benchmark(tmp_path / "shelf", model, hm, rig, repeats=1, threads=1)
    assert result["torch_ms"] > 0 and result["onnx_ms"] > 0 and result["same_valid"] == 1.0
    assert result["max_pose_diff_mm"] <= RTOL_MM * 10000


def test_errors_name_the_argument(tmp_path, capsys):
    assert main(["export", "onnx", "--out", str(tmp_path)]) == 2
    assert "--model" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="config.json"):
        OnnxModel(tmp_path)
    model = small_model()
    save_checkpoint(model, tmp_path / "m.safetensors")
    assert main(["export", "onnx", "--model", str(tmp_path / "m.safetensors"), "--out", str(tmp_path / "o")]) == 0
    written = json.loads((tmp_path / "o" / "config.json").read_text())
    assert written["cube_voxels"] == 8 and not set(TRAINING_ONLY_KEYS) & set(written)
    # a folder exported before the loss settings left ModelConfig still loads
    old = tmp_path / "old"
    shutil.copytree(tmp_path / "o", old)
    (old / "config.json").write_text(json.dumps({**written, "sigma_mm": 200.0, "train_proposals": "matched",
                                                 "loss_weights": {"fused": 5.0}}))
    assert OnnxModel(old).config == OnnxModel(tmp_path / "o").config
    onnx_model = OnnxModel(tmp_path / "o")
    rig = load_rig("builtin:shelf")
    with pytest.raises(ValueError, match="heatmaps: expected"):
        onnx_model(np.zeros((1, 5, 38, 50, 15), np.float32), rig)
    with pytest.raises(ValueError, match="rig: camera .* image size"):
        onnx_model(np.zeros((1, 3, 38, 50, 17), np.float32), load_rig("builtin:campus"))
