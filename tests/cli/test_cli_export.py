"""``fastervoxelpose export``: fp16 safetensors that load back, TorchScript nets equal to the model's."""

from __future__ import annotations

import json

import pytest
import torch

from fastervoxelpose.io.checkpoints import load_checkpoint, save_checkpoint
from fastervoxelpose.cli import main
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.runtime.export import export_torchscript, torchscript_available


@pytest.mark.skipif(not torchscript_available(), reason="this torch has no TorchScript tracer (removed in 2.16)")
def test_export_safetensors_and_torchscript(tmp_path, capsys):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        model = FasterVoxelPose(ModelConfig.shelf(cube_voxels=16, max_people=4)).eval()
        save_checkpoint(model, tmp_path / "m.safetensors")
        assert main(["export", str(tmp_path / "m.safetensors"), "--out", str(tmp_path / "out" / "small.safetensors"),
                     "--torchscript", str(tmp_path / "ts")]) == 0
        assert "float16" in capsys.readouterr().out
        back = load_checkpoint(tmp_path / "out" / "small.safetensors")
        assert back.config == model.config
        for k, v in model.state_dict().items():
            w = back.state_dict()[k]
            if v.is_floating_point():
                torch.testing.assert_close(w, v.half().float())
        cfg = ModelConfig.from_dict(json.loads((tmp_path / "ts" / "config.json").read_text()))
        assert cfg == model.config
        J, (X, Y, Z), N = 17, (80, 80, 20), 16
        with torch.no_grad():
            bev = torch.rand(2, J, X, Y)
            out = torch.jit.load(str(tmp_path / "ts" / "birds_eye.pt"))(bev)
            torch.testing.assert_close(out[0], model.birds_eye(bev)[0])
            cols = torch.rand(5, J, Z)
            torch.testing.assert_close(torch.jit.load(str(tmp_path / "ts" / "height.pt"))(cols), model.height(cols))
            planes = torch.rand(6, J, N, N)
            torch.testing.assert_close(torch.jit.load(str(tmp_path / "ts" / "plane.pt"))(planes), model.plane_net(planes))
            torch.testing.assert_close(torch.jit.load(str(tmp_path / "ts" / "weight.pt"))(planes),
                                       model.weight_net(planes))
    finally:
        torch.set_num_threads(threads)


@pytest.mark.skipif(torchscript_available(), reason="this torch has the TorchScript tracer")
def test_export_torchscript_without_the_tracer_is_a_clear_error_and_writes_nothing(tmp_path, capsys):
    model = FasterVoxelPose(ModelConfig.shelf(cube_voxels=16, max_people=4)).eval()
    save_checkpoint(model, tmp_path / "m.safetensors")
    assert main(["export", str(tmp_path / "m.safetensors"), "--out", str(tmp_path / "out" / "small.safetensors"),
                 "--torchscript", str(tmp_path / "ts")]) == 2
    err = capsys.readouterr().err
    assert "--torchscript" in err and "export onnx" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "ts").exists()
    with pytest.raises(RuntimeError, match="TorchScript tracer"):
        export_torchscript(model, tmp_path / "ts")


def test_export_needs_an_output(tmp_path, capsys):
    assert main(["export", "x.safetensors"]) == 2
    assert "--out" in capsys.readouterr().err
