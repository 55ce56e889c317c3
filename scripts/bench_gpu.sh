#!/usr/bin/env bash
# The end-to-end benchmark on a CUDA GPU, as one prepared script (docs/PERFORMANCE.md, "GPU path").
#
# Runs `fastervoxelpose bench e2e --device cuda` in the Panoptic setting (5 HD cameras, 240x128
# heatmaps, 15 joints, 80x80x20, 64^3 cubes, 4 people, batch 1, backbone excluded). The heatmaps
# start on the GPU, as the 2D backbone leaves them. Variants, measured in the same run:
#   * torch geometry on the GPU (grid_sample) + GPU CNNs, fp32 and bf16;
#   * Rust CPU geometry + GPU CNNs, fp32 and bf16 (the heatmaps are copied to the host once per
#     frame, channel-last, and the planes back; "transfers" in the breakdown);
#   * Rust CPU geometry + GPU CNNs (bf16) pipelined: two frames in flight, one worker thread and
#     CUDA stream each, so the geometry of one frame overlaps the CNNs of the other.
# Every stage boundary calls torch.cuda.synchronize() in the breakdown frames only; the timed
# frames synchronise once per frame.
#
# Usage: scripts/bench_gpu.sh [--device cuda|cpu] [--repeats N] [--out DIR]
#   --device cpu is the dry run (the same code paths on the CPU, tiny repeats by default).
set -euo pipefail
cd "$(dirname "$0")/.."

device=cuda
repeats=""
out=out/bench_gpu
while [ $# -gt 0 ]; do
    case "$1" in
        --device) device="$2"; shift 2 ;;
        --repeats) repeats="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
        *) echo "bench_gpu.sh: error: unknown argument $1 (expected --device, --repeats or --out)" >&2; exit 2 ;;
    esac
done
if [ -z "$repeats" ]; then
    if [ "$device" = cpu ]; then repeats=2; else repeats=200; fi
fi
python="${PYTHON:-.venv/bin/python}"
[ -x "$python" ] || python=python3
# A short OpenMP spin unless a policy is set (see python/fastervoxelpose/threading_defaults.py).
[ -n "${OMP_WAIT_POLICY:-}" ] || export GOMP_SPINCOUNT="${GOMP_SPINCOUNT:-3000}"
mkdir -p "$out"

if [ "$device" != cpu ]; then
    "$python" - <<'PY'
import sys, torch
if not torch.cuda.is_available():
    sys.exit("bench_gpu.sh: error: --device cuda asked for, but torch sees no CUDA device (torch %s)" % torch.__version__)
print("GPU:", torch.cuda.get_device_name(0), "| torch", torch.__version__, "| CUDA", torch.version.cuda)
PY
    command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv || true
fi

rounds=4
pipelined=$(( repeats / 2 > 2 ? repeats / 2 : 2 ))
[ "$device" = cpu ] && rounds=1
"$python" -m fastervoxelpose.bench e2e --device "$device" --repeats "$repeats" --rounds "$rounds" \
    --pipelined-frames "$pipelined" --json "$out/e2e_$device.json" | tee "$out/e2e_$device.txt"
echo "bench_gpu.sh: wrote $out/e2e_$device.json and $out/e2e_$device.txt"
