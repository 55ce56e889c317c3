"""Runs every ``fastervoxelpose`` command of docs/cli.md (bash blocks), in a temporary folder,
with ../shared/data resolved, a small untrained model for ``--model shelf`` when the shipped one
is absent, at most 3 frames for ``infer`` (and the ``export onnx`` folder written first for
``infer --onnx DIR``)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import torch

from conftest import DATA, data_path
from fastervoxelpose.io.checkpoints import save_checkpoint
from fastervoxelpose.cli import main
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.runtime.zoo import available_models

DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", DOC.read_text(), flags=re.S)
    lines = "\n".join(blocks).replace("\\\n", " ").splitlines()
    return [line.strip() for line in lines if line.strip().startswith("fastervoxelpose ")]


def made_up_detector(path: str) -> None:
    import importlib.util

    pytest.importorskip("rtmlib")
    spec = importlib.util.spec_from_file_location("made_up_detector", DOC.parents[1] / "examples" / "made_up_detector.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(path)


def test_doc_has_the_commands():
    names = {c.split()[1] for c in commands()}
    assert {"demo", "infer", "calib"} <= names


@pytest.mark.parametrize("command", commands())
def test_doc_command_runs(command, tmp_path, monkeypatch, capsys):
    data_path()  # skip without ../shared/data
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        monkeypatch.chdir(tmp_path)
        argv = shlex.split(command.replace("../shared/data", str(DATA)))[1:]
        if argv[0] in ("infer", "demo") and "shelf" not in available_models():
            model = tmp_path / "small.safetensors"
            save_checkpoint(FasterVoxelPose(ModelConfig.shelf(cube_voxels=16, max_people=4)), model)
            if "--model" in argv:
                argv[argv.index("--model") + 1] = str(model)
            else:
                argv += ["--model", str(model)]
        if argv[0] == "infer":
            argv += ["--max-frames", "3", "--no-progress"]
        if argv[0] == "infer" and "--onnx" in argv:  # the folder the doc's 'export onnx' command writes
            spec = argv[argv.index("--model") + 1] if "--model" in argv else "shelf"
            assert main(["export", "onnx", "--model", spec, "--out", argv[argv.index("--onnx") + 1]]) == 0
        if argv[0] == "demo":
            argv += ["--frames", "2"]
        if "--detector-model" in argv:  # the made-up detector the doc writes first (examples/made_up_detector.py)
            made_up_detector(argv[argv.index("--detector-model") + 1])
        assert main(argv) == 0, command
        out = capsys.readouterr().out
        if argv[:2] == ["calib", "check"]:
            assert "capture space seen by >= 2 cameras" in out
            if "--picture" in argv:
                assert Path(argv[argv.index("--picture") + 1]).stat().st_size > 0
        else:
            assert "wrote" in out
        if argv[0] == "infer":
            assert Path(argv[argv.index("--out") + 1]).read_text().count("\n") == 3
    finally:
        torch.set_num_threads(threads)


def test_doc_python_examples_run(tmp_path, monkeypatch, capsys):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        monkeypatch.chdir(tmp_path)
        # The ONNX example loads what the documented 'export onnx' command writes: run it first.
        assert main(["export", "onnx", "--model", "shelf", "--out", "shelf_onnx"]) == 0
        for i, block in enumerate(re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)):
            exec(compile(block, f"docs/cli.md python example {i}", "exec"), {})
        assert "[0, 5, 10]" in capsys.readouterr().out
    finally:
        torch.set_num_threads(threads)
