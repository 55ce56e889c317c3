"""``fastervoxelpose bench all --out DIR``: every suite, one after the other, each in its own
process with the benchmark's thread defaults (a short OpenMP spin, ``GOMP_SPINCOUNT=3000``, unless
the environment sets a policy; torch and rayon on all cores; see ``bench threads``); then the
tables (``DIR/tables.md``, one JSON per suite) and the PNG plots (``--images``,
``docs/images/perf_*.png`` by default) that docs/PERFORMANCE.md shows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from ..core.threading_defaults import set_default_spin
from .common import hardware, load_average

__all__ = ["SUITE_ARGS", "run_all", "write_report", "plot_reports"]

#: report name -> (suite, arguments of the full run, arguments of ``--quick``: a smoke run of seconds)
SUITE_ARGS: dict[str, tuple[str, list[str], list[str]]] = {
    "threads": ("threads", ["--frames", "8"], ["--frames", "1", "--no-competitor"]),
    "volume": ("volume", ["--repeats", "30"], ["--repeats", "1"]),
    "e2e": ("e2e", ["--repeats", "40", "--rounds", "5", "--pipelined-frames", "16"],
            ["--repeats", "1", "--rounds", "1", "--pipelined-frames", "2", "--people", "2", "--cube-voxels", "32"]),
    "e2e_32": ("e2e", ["--repeats", "40", "--rounds", "5", "--cube-voxels", "32"],
               ["--repeats", "1", "--rounds", "1", "--people", "1", "--cube-voxels", "32"]),
    "voxelpose": ("voxelpose", ["--repeats", "2", "--faster-repeats", "20"],
                  ["--repeats", "1", "--faster-repeats", "1", "--people", "1", "--cube-voxels", "16",
                   "--precision", "bf16"]),
    "scaling": ("scaling", ["--repeats", "5"],
                ["--repeats", "1", "--people", "1", "2", "--cameras", "3", "--spaces", "8", "--cubes", "16"]),
}

#: The paper's appendix table (Faster VoxelPose, RTX 2080 Ti, ms), people 1..10.
PAPER_PEOPLE_TOTAL_MS = (31.43, 31.57, 31.93, 33.25, 35.00, 36.90, 38.07, 39.08, 42.31, 44.33)


def benchmark_env() -> dict[str, str]:
    env = dict(os.environ)
    set_default_spin(env)
    return env


def run_all(out: Path, quick: bool = False, suites: list[str] | None = None) -> dict[str, dict[str, Any]]:
    """Runs the suites as child processes, each writing ``out/<suite>.json``; returns the reports."""
    out.mkdir(parents=True, exist_ok=True)
    reports: dict[str, dict[str, Any]] = {}
    for name, (suite, full, smoke) in SUITE_ARGS.items():
        if suites and name not in suites:
            continue
        path = out / f"{name}.json"
        cmd = [sys.executable, "-m", "fastervoxelpose.bench", suite, *(smoke if quick else full), "--json", str(path)]
        start = time.perf_counter()
        print(f"[bench all] {' '.join(cmd[2:])}  (load average {load_average()[0]:.2f})", flush=True)
        done = subprocess.run(cmd, env=benchmark_env(), capture_output=True, text=True)
        (out / f"{name}.txt").write_text(done.stdout + done.stderr)
        if done.returncode != 0:
            raise RuntimeError(f"bench {suite} failed ({done.returncode}): {done.stderr[-2000:]}")
        print(f"[bench all] {name} done in {time.perf_counter() - start:.0f} s", flush=True)
        reports[name] = json.loads(path.read_text())
        reports[name]["wall_s"] = time.perf_counter() - start
    return reports


def write_report(reports: dict[str, dict[str, Any]], out: Path, images: Path | None) -> Path:
    """``out/tables.md`` with every suite's table, and the plots when ``images`` is given."""
    from .end_to_end import format_e2e
    from .scaling import format_scaling
    from .threads import format_threads
    from .voxelpose_baseline import format_voxelpose

    first = next(iter(reports.values()), {})
    parts = [f"Hardware (as the suites saw it): {json.dumps(first.get('hardware', hardware()))}", ""]
    if "threads" in reports:
        parts += ["## Thread settings", "", format_threads(reports["threads"]), ""]
    if "volume" in reports:
        rows = reports["volume"]["rows"]
        parts += ["## Volume core", "", "| kernel | Rust ms | torch ms | ratio | target |", "|---|---:|---:|---:|---|"]
        parts += [f"| {r['kernel']} | {r['rust_ms']:.3f} | {r['torch_ms']:.3f} | {r['ratio']:.1f}x | {r['target']} |"
                  for r in rows]
        parts.append("")
    for name in ("e2e", "e2e_32"):
        if name in reports:
            r = reports[name]
            parts += [f"## End to end, {r['setting']['cube']} cubes, {r['setting']['people']} people", "",
                      f"load average {r['load_average_before'][0]:.2f} -> {r['load_average_after'][0]:.2f}; "
                      f"{r['setting']['model']}", "", format_e2e(r), ""]
    if "voxelpose" in reports:
        r = reports["voxelpose"]
        parts += ["## VoxelPose baseline", "",
                  f"load average {r['load_average_before'][0]:.2f} -> {r['load_average_after'][0]:.2f}", "",
                  format_voxelpose(r), ""]
    if "scaling" in reports:
        r = reports["scaling"]
        parts += ["## Scaling", "", f"load average {r['load_average_before'][0]:.2f} -> {r['load_average_after'][0]:.2f}",
                  "", format_scaling(r), ""]
    if images is not None:
        written = plot_reports(reports, images)
        parts += ["## Plots", ""] + [f"* {p}" for p in written]
    path = out / "tables.md"
    path.write_text("\n".join(parts) + "\n")
    return path


def plot_reports(reports: dict[str, dict[str, Any]], images: Path) -> list[Path]:
    """The PNG plots of the reports present; returns the files written."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - matplotlib is a dependency
        raise ValueError("--images: plotting needs matplotlib (pip install matplotlib)") from exc
    from .end_to_end import STAGES

    images.mkdir(parents=True, exist_ok=True)
    written = []
    if "e2e" in reports:
        variants = reports["e2e"]["variants"]
        fig, ax = plt.subplots(figsize=(8, 4.5))
        bottom = [0.0] * len(variants)
        for stage in STAGES:
            values = [v["breakdown_ms"][stage] for v in variants]
            ax.bar([v["name"] for v in variants], values, bottom=bottom, label=stage)
            bottom = [b + v for b, v in zip(bottom, values)]
        ax.axhline(1e3 / 30, color="k", ls="--", lw=1, label="30 frames/s")
        ax.set_ylabel("ms per frame (median per module, stacked)")
        ax.set_title(f"End to end, Panoptic setting, {reports['e2e']['setting']['people']} people")
        ax.legend(fontsize=7, ncol=2)
        ax.tick_params(axis="x", labelsize=7)
        written.append(_save(fig, images / "perf_e2e_breakdown.png"))
    if "scaling" in reports:
        sc = reports["scaling"]
        fig, ax = plt.subplots(figsize=(6, 4))
        for bf16, style in ((True, "-"), (False, ":")):
            rows = [r for r in sc["people"] if r["case"]["bf16"] == bf16]
            if rows:
                people = [r["case"]["people"] for r in rows]
                tag = "bf16" if bf16 else "fp32"
                ax.plot(people, [r["median_ms"] for r in rows], "o" + style, label=f"total ({tag})")
                ax.plot(people, [r["hdn_ms"] for r in rows], "s" + style, label=f"HDN ({tag})")
                ax.plot(people, [r["jln_ms"] for r in rows], "^" + style, label=f"JLN ({tag})")
        ax.plot(range(1, 11), PAPER_PEOPLE_TOTAL_MS, "k--", label="paper total (RTX 2080 Ti)")
        ax.set_xlabel("people")
        ax.set_ylabel("ms per frame")
        ax.set_title("Time vs people (Panoptic rig, 64^3)")
        ax.legend(fontsize=7)
        written.append(_save(fig, images / "perf_people.png"))
        fig, ax = plt.subplots(figsize=(6, 4))
        for space in sorted({r["case"]["space_m"] for r in sc["spaces"]}):
            rows = [r for r in sc["spaces"] if r["case"]["space_m"] == space]
            ax.plot([r["case"]["cameras"] for r in rows], [r["median_ms"] for r in rows], "o-",
                    label=f"{space:g} x {space:g} m, total")
            ax.plot([r["case"]["cameras"] for r in rows], [r["hdn_ms"] for r in rows], "s:",
                    label=f"{space:g} x {space:g} m, HDN")
        ax.set_xlabel("cameras")
        ax.set_ylabel("ms per frame")
        ax.set_title("Time vs cameras and space (10 people, bf16)")
        ax.legend(fontsize=7)
        written.append(_save(fig, images / "perf_spaces.png"))
        cubes = sc["cubes"]
        if cubes:
            fig, ax = plt.subplots(figsize=(6, 4))
            n = [r["networks"]["cube_voxels"] for r in cubes]
            ax.plot(n, [r["breakdown_ms"]["JLN"] for r in cubes], "o-", label="JLN CNNs ms")
            ax.plot(n, [r["breakdown_ms"]["person planes"] for r in cubes], "s-", label="person planes ms")
            ax.set_xlabel("JLN cube voxels per axis")
            ax.set_ylabel("ms per frame (4 people)")
            ax2 = ax.twinx()
            ax2.plot(n, [4 * r["networks"]["jln_macs_per_person"] / 1e9 for r in cubes], "k^--", label="JLN GMACs")
            ax2.set_ylabel("JLN GMACs per frame (4 people)")
            ax.legend(loc="upper left", fontsize=7)
            ax2.legend(loc="lower right", fontsize=7)
            ax.set_title("JLN cube size")
            written.append(_save(fig, images / "perf_cubes.png"))
    return written


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="folder for the JSON reports, raw outputs and tables.md")
    parser.add_argument("--images", default="docs/images", help="folder for the PNG plots ('' for none)")
    parser.add_argument("--quick", action="store_true", help="a smoke run with tiny repeats (not for the doc)")
    parser.add_argument("--suites", nargs="+", choices=list(SUITE_ARGS), help="only these suites")
    parser.add_argument("--from-json", action="store_true", help="rebuild tables and plots from --out's JSON files")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if args.from_json:
        if not out.is_dir():
            raise FileNotFoundError(f"--out: {out} is not a folder")
        reports = {s: json.loads((out / f"{s}.json").read_text()) for s in SUITE_ARGS if (out / f"{s}.json").exists()}
        if not reports:
            raise FileNotFoundError(f"--out: no suite JSON in {out}")
    else:
        reports = run_all(out, args.quick, args.suites)
    path = write_report(reports, out, Path(args.images) if args.images else None)
    print(path.read_text())
    return 0
