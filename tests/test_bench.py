"""The benchmark command runs and prints every kernel with its torch ratio (no timing asserted)."""

from __future__ import annotations

import json

import torch

from fastervoxelpose.cli import main


def test_bench_volume_runs_and_reports_every_kernel(tmp_path, capsys):
    threads = torch.get_num_threads()
    try:
        assert main(["bench", "volume", "--repeats", "1", "--people", "2", "--json", str(tmp_path / "b.json")]) == 0
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    for kernel in ("table build", "bird's-eye map", "columns at 10 cells", "person planes, 2 people", "per person"):
        assert kernel in out
    rows = json.loads((tmp_path / "b.json").read_text())["rows"]
    assert len(rows) == 5 and all(r["rust_ms"] > 0 and r["torch_ms"] > 0 and r["ratio"] > 0 for r in rows)
