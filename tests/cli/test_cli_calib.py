"""``fastervoxelpose calib check|convert`` on the real rigs, and ``--help`` of every command."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import data_path
from fastervoxelpose.cli import COMMANDS, main
from fastervoxelpose.rigs.formats import load_rig


def test_help_for_every_command(capsys):
    for name in COMMANDS:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        assert "usage: fastervoxelpose " + name in capsys.readouterr().out
    for action in ("check", "convert"):
        with pytest.raises(SystemExit):
            main(["calib", action, "--help"])
        assert "--rig" in capsys.readouterr().out


def test_check_real_rigs(capsys):
    shelf = data_path("shelf", "calibration_shelf.json")
    assert main(["calib", "check", "--rig", str(shelf), "--image-size", "1032", "776",
                 "--space-center", "450", "-320", "800", "--strict"]) == 0
    out = capsys.readouterr().out
    assert "5 cameras" in out and "no warnings" in out and "seen by >= 2 cameras" in out
    toml = data_path("pose2sim_balancing", "S00_Calibration", "Calib_qualisys.toml")
    assert main(["calib", "check", "--rig", str(toml), "--space-center", "0", "0", "1000",
                 "--space-size", "4000", "4000", "2000"]) == 0
    out = capsys.readouterr().out
    assert "cam_04" in out and "no warnings" in out


def test_check_draws_where_the_rig_sees(tmp_path, capsys):
    toml = data_path("pose2sim_balancing", "S00_Calibration", "Calib_qualisys.toml")
    picture = tmp_path / "coverage.png"
    assert main(["calib", "check", "--rig", str(toml), "--space-center", "-900", "0", "800",
                 "--space-size", "6000", "6000", "2000", "--picture", str(picture)]) == 0
    assert f"wrote {picture}" in capsys.readouterr().out
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from fastervoxelpose.rigs.check import seen_counts
    from fastervoxelpose.core.space import Space
    rig = load_rig(toml)
    counts = seen_counts(rig, Space((6000.0, 6000.0, 2000.0), (-900.0, 0.0, 800.0), (16, 16, 4)), (16, 16, 5))
    assert counts.shape == (16, 16, 5) and counts.min() >= 0 and counts.max() <= len(rig)
    assert 0.2 < np.mean(counts >= 2) < 0.5  # the docs' 33 % (a 6 x 6 m space for four 36-degree views)


def test_check_warns_on_centimetres(tmp_path, capsys):
    rig = load_rig(data_path("pose2sim_balancing", "S00_Calibration", "Calib_qualisys.toml"), units_per_mm=1e-2)
    from fastervoxelpose.rigs.formats import save_canonical
    save_canonical(rig, tmp_path / "cm.json")
    assert main(["calib", "check", "--rig", str(tmp_path / "cm.json"), "--space-center", "0", "0", "100",
                 "--space-size", "400", "400", "200", "--strict"]) == 1
    assert "centimetres" in capsys.readouterr().out


@pytest.mark.parametrize("target,name", [("canonical", "rig.json"), ("voxelpose", "rig.json"),
                                         ("opencv", "rig_dir"), ("pose2sim", "rig.toml")])
def test_convert_round_trip(tmp_path, capsys, target, name):
    src = data_path("pose2sim_balancing", "S00_Calibration", "Calib_qualisys.toml")
    out = tmp_path / name
    assert main(["calib", "convert", "--rig", str(src), "--to", target, "--out", str(out)]) == 0
    assert f"as {target}" in capsys.readouterr().out
    a = load_rig(src)
    b = load_rig(out, image_size=(1088, 1920))
    pts = np.array([[0.0, 0.0, 1000.0], [-1300.0, -70.0, 900.0], [500.0, 400.0, 100.0]])
    for ca, cb in zip(a, b):
        np.testing.assert_allclose(cb.project(pts)[0], ca.project(pts)[0], atol=1e-3)


def test_convert_panoptic_needs_names(capsys):
    calib = data_path("panoptic", "160906_band1", "calibration_160906_band1.json")
    assert main(["calib", "check", "--rig", str(calib)]) == 2
    assert "names" in capsys.readouterr().err
    assert main(["calib", "check", "--rig", str(calib), "--rig-cameras", "00_03", "00_06", "00_12",
                 "--space-center", "0", "-500", "800"]) == 0
    assert "00_12" in capsys.readouterr().out
