"""The training benchmarks: ``bench train`` (samples/s per core of training settings) and
``bench widths`` (the narrower networks' parameters, MACs and times)."""

from __future__ import annotations

from fastervoxelpose.bench.train_step import MALLOC_ENV, SETTINGS, samples_per_second
from fastervoxelpose.bench.widths import Variant, format_widths, widths_benchmark


def test_samples_per_second_leaves_out_the_warm_up_step(tmp_path):
    csv = tmp_path / "train.csv"
    csv.write_text("step,elapsed_s,cpu_s\n1,10.0,5.0\n2,11.0,5.5\n3,12.0,6.0\n4,13.0,6.5\n")
    assert samples_per_second(csv, batch_size=2) == (2.0, 4.0, 3)


def test_the_baseline_is_the_step_before_this_work():
    baseline = SETTINGS[0]
    assert baseline.overrides == {"run.keep_freed_memory": False} and not baseline.env and baseline.cores == 1
    assert all(s.cores == 2 for s in SETTINGS if any(k in s.label for k in ("workers", "threads", "processes")))
    assert [s.processes for s in SETTINGS].count(2) == 1
    assert set(MALLOC_ENV) == {"MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_"}


def test_widths_report_halves_the_joint_macs_about_fourfold():
    report = widths_benchmark(people=1, repeats=1, variants=(Variant(32, 32, 32), Variant(32, 16, 32)))
    ref, narrow = report["rows"]
    assert narrow["hdn_macs"] == ref["hdn_macs"]
    assert 0.2 < narrow["jln_macs"] / ref["jln_macs"] < 0.35
    assert narrow["parameters"] < ref["parameters"]
    table = format_widths(report)
    assert "| detector 32, joint 16, 32^3 |" in table and table.count("\n") == 4
