"""The benchmark commands: output structure, the staged runner against the model, the MAC counter
on hand-computed layers (no timing asserted)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn

from fastervoxelpose import _core
from fastervoxelpose.bench import panoptic_rig, scene_heatmaps, scene_poses
from fastervoxelpose.bench.common import cpu_flags, cpu_model, rust_simd_path
from fastervoxelpose.bench.end_to_end import STAGES, FrameRunner, Sections, panoptic_model, run_pipelined
from fastervoxelpose.bench.report import plot_reports, write_report
from fastervoxelpose.bench.scaling import Case, count_macs, network_macs, run_case
from fastervoxelpose.bench.voxelpose_baseline import V2VNet
from fastervoxelpose.cli import main


@pytest.fixture(autouse=True)
def restore_torch_threads():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def scene():
    model, _ = panoptic_model(32)
    rig = panoptic_rig()
    truth = scene_poses(3)
    return model, rig, truth, scene_heatmaps(rig, model.config.heatmap_geometry, truth)


def test_bench_volume_runs_and_reports_every_kernel(tmp_path, capsys):
    assert main(["bench", "volume", "--repeats", "1", "--people", "2", "--statistic", "min",
                 "--json", str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "min of 1 calls" in out
    for kernel in ("table build", "prepare heatmaps", "bird's-eye map", "columns at 10 cells", "person planes, 2 people", "per person"):
        assert kernel in out
    report = json.loads((tmp_path / "b.json").read_text())
    rows = report["rows"]
    # The SIMD path of the kernels, and why, as the CPU's own flags say it should be.
    path, reason = _core.simd_path()
    assert f"Rust kernels: SIMD path {path} ({reason})" in out and report["rust_simd"] == f"{path} ({reason})"
    assert cpu_model() in out
    if flags := cpu_flags():
        expected = ("avx512" if {"avx512f", "avx512vl", "avx512bw", "avx512dq", "avx2", "fma"} <= flags
                    else "avx2" if {"avx2", "fma"} <= flags else "baseline")
        assert path == expected, (path, reason)
    assert len(rows) == 6 and all(r["rust_ms"] > 0 and r["torch_ms"] > 0 and r["ratio"] > 0 for r in rows)
    # The benchmark flushes subnormals for the torch reference and must give IEEE arithmetic back.
    assert np.array([1e-310]) * 1.0 != 0.0


def test_an_old_compiled_core_is_named_not_a_crash(monkeypatch):
    monkeypatch.delattr(_core, "simd_path")
    assert rust_simd_path().startswith("unknown (the compiled Rust core predates simd_path")


def test_scene_heatmaps_peak_where_the_joints_project():
    rig = panoptic_rig()
    model, _ = panoptic_model(32)
    geometry = model.config.heatmap_geometry
    truth = scene_poses(1)
    heatmaps = scene_heatmaps(rig, geometry, truth)
    px, ok = rig[0].project(truth[0])
    hm = geometry.image_to_heatmap_points(px)
    joint = int(np.flatnonzero(ok)[0])
    x, y = np.floor(hm[joint]).astype(int)
    assert heatmaps[0, y, x, joint] == pytest.approx(1.0, abs=1e-6)


def test_mac_counter_matches_hand_counts():
    conv = nn.Conv2d(3, 8, 3, padding=1)  # 10x10 out x 8 channels x (3 x 3 x 3) taps
    assert count_macs(conv, torch.zeros(1, 3, 10, 10)) == 10 * 10 * 8 * 3 * 9
    grouped = nn.Conv1d(4, 6, 5, groups=2)  # 16 outputs x 6 channels x (2 x 5) taps
    assert count_macs(grouped, torch.zeros(2, 4, 20)) == 2 * 16 * 6 * 2 * 5
    deconv = nn.ConvTranspose2d(4, 2, 2, stride=2)  # every input element x 2 outputs x 4 taps
    assert count_macs(deconv, torch.zeros(1, 4, 5, 5)) == 100 * 2 * 4
    net = nn.Sequential(nn.Conv3d(2, 3, 3, padding=1), nn.ReLU(), nn.Flatten(), nn.Linear(3 * 64, 7))
    assert count_macs(net, torch.zeros(1, 2, 4, 4, 4)) == 64 * 3 * 2 * 27 + 7 * 192


def test_jln_macs_grow_with_the_plane_area_and_parameters_do_not():
    small, large = network_macs(16), network_macs(32)
    # everything but the weight net's two linear layers (3 planes x 15 joints x (32x64 + 64x1)) is
    # convolutional and grows with the plane area
    linear = 3 * 15 * (32 * 64 + 64)
    assert large["jln_macs_per_person"] - linear == 4 * (small["jln_macs_per_person"] - linear)
    assert large["jln_parameters"] == small["jln_parameters"] == 1_114_831 + 2_561  # reference-method.md §15
    assert large["hdn_macs"] == small["hdn_macs"] > 0


def test_v2v_parameter_counts_match_the_reference_derivation():
    # reference-method.md §15 (BN running statistics excluded): root 3,317,921, pose 3,318,383 at J = 15
    assert sum(p.numel() for p in V2VNet(15, 1).parameters()) == 3_317_921
    assert sum(p.numel() for p in V2VNet(15, 15).parameters()) == 3_318_383


def test_staged_runner_gives_the_models_poses(scene):
    model, rig, truth, heatmaps = scene
    runner = FrameRunner(model, rig, geometry="rust", bf16=False, people=None)
    sections = Sections()
    result = runner.run(runner.prepare(heatmaps), sections)
    with torch.inference_mode():
        out = runner.model(torch.from_numpy(heatmaps)[None], rig)
    expected = out.poses[0][out.valid[0]].numpy()
    assert len(result.poses) == len(expected) > 0
    np.testing.assert_allclose(result.poses, expected, atol=1e-3)
    np.testing.assert_allclose(result.roots, out.roots[0][out.valid[0]].numpy(), atol=1e-3)
    assert set(sections.totals) <= set(STAGES) and sections.totals["JLN"] > 0
    # the fixed-workload mode runs exactly P proposals; the torch geometry gives the same poses
    fixed = FrameRunner(model, rig, geometry="rust", people=5)
    reference = FrameRunner(model, rig, geometry="torch", people=5)
    a, b = fixed.run(fixed.prepare(heatmaps)), reference.run(reference.prepare(heatmaps))
    assert a.poses.shape == b.poses.shape == (5, 15, 3)
    np.testing.assert_allclose(a.poses, b.poses, atol=0.05)


def test_pipelined_frames_give_the_serial_results(scene):
    model, rig, _, heatmaps = scene
    runner = FrameRunner(model, rig, geometry="rust", bf16=True, people=2)
    x = runner.prepare(heatmaps)
    _, serial = run_pipelined(runner, [x] * 3, in_flight=1)
    ms, overlapped = run_pipelined(runner, [x] * 3, in_flight=2)
    assert ms > 0 and len(overlapped) == 3
    for s, o in zip(serial, overlapped):
        np.testing.assert_array_equal(s.poses, o.poses)


def test_runner_rejects_bad_arguments(scene):
    model, rig, _, _ = scene
    with pytest.raises(ValueError, match="geometry"):
        FrameRunner(model, rig, geometry="numpy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="people"):
        FrameRunner(model, rig, people=11)
    with pytest.raises(ValueError, match="--case"):
        Case.parse("ring,12")
    assert Case.parse(Case(12, 16.0, 10).spec()) == Case(12, 16.0, 10)


def test_e2e_reports_every_module_and_variant_and_the_plots(tmp_path, capsys):
    path = tmp_path / "e2e.json"
    assert main(["bench", "e2e", "--repeats", "1", "--rounds", "1", "--people", "2", "--cube-voxels", "32",
                 "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "| **total (median, ms)** |" in out and "bf16 vs fp32" in out
    report = json.loads(path.read_text())
    names = [v["name"] for v in report["variants"]]
    assert names == ["rust geometry, fp32 CNNs", "rust geometry, bf16 CNNs", "torch geometry, fp32 CNNs",
                     "torch geometry, bf16 CNNs"]
    for v in report["variants"]:
        assert set(v["breakdown_ms"]) == set(STAGES) and v["median_ms"] > 0 and v["people_run"] == 2
        assert np.isfinite(v["gt_mpjpe_mm"])
    assert report["accuracy"]["rust vs torch geometry (fp32)"]["mean_joint_difference_mm"] < 0.5
    assert len(report["ratios"]) == 3
    scaling = {"people": [], "spaces": [], "cubes": []}
    case = run_case(Case(3, 8.0, 1, 16, "ring", True), repeats=1, warmup=0)
    case["peak_rss_mb"] = case["peak_rss_mb_self"]
    case["networks"] = network_macs(16)
    scaling["spaces"].append(case)
    scaling["cubes"].append(case)
    assert case["table_bytes"] > 0 and set(case["breakdown_ms"]) == set(STAGES)
    reports = {"e2e": report, "scaling": {"load_average_before": [0.0] * 3, "load_average_after": [0.0] * 3,
                                          **scaling}}
    tables = write_report(reports, tmp_path, None)
    assert "## End to end" in tables.read_text() and "## Scaling" in tables.read_text()
    written = plot_reports(reports, tmp_path / "images")
    assert [p.name for p in written] == ["perf_e2e_breakdown.png", "perf_people.png", "perf_spaces.png",
                                         "perf_cubes.png"]
    assert all(p.stat().st_size > 1000 for p in written)


def test_the_short_openmp_spin_is_a_default_the_user_can_override():
    from fastervoxelpose.core.threading_defaults import SHORT_SPIN_COUNT, set_default_spin, spin_setting

    env: dict[str, str] = {}
    set_default_spin(env)
    assert env == {"GOMP_SPINCOUNT": SHORT_SPIN_COUNT} and spin_setting(env) == f"GOMP_SPINCOUNT={SHORT_SPIN_COUNT}"
    for chosen in ({"OMP_WAIT_POLICY": "PASSIVE"}, {"GOMP_SPINCOUNT": "0"}):
        env = dict(chosen)
        set_default_spin(env)
        assert env == chosen
    assert spin_setting({}) == "OpenMP default"


def test_thread_settings_give_their_children_exactly_their_spin_variables():
    from fastervoxelpose.bench.threads import SETTINGS, Setting

    inherited = {"OMP_WAIT_POLICY": "ACTIVE", "GOMP_SPINCOUNT": "7", "PATH": "/bin"}
    spins = {s.wait_policy: s.child_env(inherited) for s in SETTINGS}
    assert spins["default"] == {"PATH": "/bin"}
    assert spins["PASSIVE"] == {"PATH": "/bin", "OMP_WAIT_POLICY": "PASSIVE"}
    assert spins["short spin"] == {"PATH": "/bin", "GOMP_SPINCOUNT": "3000"}
    with pytest.raises(ValueError, match="wait_policy"):
        Setting(2, "ACTIVE").child_env({})


def test_benchmarks_note_libgomps_long_spin_only_when_it_is_on(monkeypatch):
    from fastervoxelpose.core.threading_defaults import long_spin_note

    monkeypatch.delenv("GOMP_SPINCOUNT", raising=False)
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    assert "can slow a frame" in (long_spin_note("a frame") or "")
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    assert long_spin_note("a frame") is None


def test_bench_embed_reports_dtypes_batch_and_pickle(tmp_path, capsys):
    assert main(["bench", "embed", "--repeats", "1", "--json", str(tmp_path / "e.json")]) == 0
    out = capsys.readouterr().out
    for case in ("float32 frame", "float16 numpy frame", "bfloat16 torch frame", "float64 torch frame",
                 "conversion alone", "batch of 4", "unpickle a builder", "a pickled builder:"):
        assert case in out
    report = json.loads((tmp_path / "e.json").read_text())
    assert len(report["rows"]) == 13 and report["table_mib"] > 1 and 0 < report["pickle_kib"] < 64


def test_bench_infer_gates_the_proposals_and_keeps_the_people(capsys):
    """The packaged Pose2Sim sample: the gate runs the joint network on fewer proposals than the
    ungated run, and the same people come out (no timing asserted)."""
    from fastervoxelpose.bench.infer import infer_benchmark
    from fastervoxelpose.zoo import available_models

    if "universal" not in available_models():
        pytest.skip("the shipped 'universal' model is not installed")
    alone, before, gated = infer_benchmark(rounds=1, max_frames=3)
    assert alone["proposals"] == before["proposals"] > gated["proposals"] >= gated["people"] >= 1
    assert before["people"] == gated["people"] and alone["people"] == alone["proposals"]
    assert main(["bench", "infer", "--rounds", "1", "--max-frames", "2"]) == 0
    out = capsys.readouterr().out
    assert "proposal gate (default)" in out and "vs before" in out
