#!/usr/bin/env bash
# Builds the wheel users install (abi3 for CPython >= 3.11, tagged manylinux2014 = glibc >= 2.17,
# linked through zig from the `ziglang` PyPI package), installs it into a fresh virtual
# environment with no Rust toolchain on the PATH (dependencies from PyPI), and runs a smoke test
# there: import, `fastervoxelpose bench volume --repeats 3`, and `fastervoxelpose infer` on the real
# Pose2Sim folders when ../shared/data exists. Called by scripts/test.sh after setup.sh.
# SKIP_WHEEL_SMOKE=1 skips it (local runs; CI always runs it). WHEEL_OUT=DIR keeps the wheel there.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${SKIP_WHEEL_SMOKE:-0}" = 1 ]; then
    echo "wheel: skipped (SKIP_WHEEL_SMOKE=1)"
    exit 0
fi
ROOT=$PWD
WORK=$(mktemp -d "${TMPDIR:-/tmp}/fastervoxelpose-wheel.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
start=$SECONDS

echo "== wheel: maturin build --release --zig --compatibility manylinux2014"
# maturin finds zig as `python -m ziglang` of the python on the PATH: the project's venv.
PATH="$ROOT/.venv/bin:$PATH" maturin build --quiet --release --zig --compatibility manylinux2014 \
    --out "$WORK/dist"
wheels=("$WORK"/dist/fastervoxelpose-*.whl)
[ "${#wheels[@]}" = 1 ] && [ -f "${wheels[0]}" ] || { echo "wheel: expected one wheel in $WORK/dist"; exit 1; }
WHEEL=${wheels[0]}
case "$(basename "$WHEEL")" in
    *-cp311-abi3-*manylinux_2_17_x86_64*.whl | *-cp311-abi3-manylinux2014_x86_64*.whl) ;;
    *) echo "wheel: expected an abi3 manylinux2014 (glibc 2.17) x86_64 wheel, got $(basename "$WHEEL")"; exit 1 ;;
esac
echo "wheel: $(basename "$WHEEL"), $(du -h "$WHEEL" | cut -f1)"
if [ -n "${WHEEL_OUT:-}" ]; then
    mkdir -p "$WHEEL_OUT" && cp "$WHEEL" "$WHEEL_OUT/"
fi

echo "== wheel: install into a fresh venv, no Rust toolchain on the PATH"
BASE_PYTHON=$(.venv/bin/python -c 'import sys; print(sys._base_executable)')
"$BASE_PYTHON" -m venv "$WORK/venv"
# Only the venv and the system directories: no ~/.cargo/bin, no project .venv.
SMOKE_PATH="$WORK/venv/bin:/usr/local/bin:/usr/bin:/bin"
for tool in cargo rustc maturin; do
    if PATH=$SMOKE_PATH command -v "$tool" >/dev/null; then
        echo "wheel: $tool is on the smoke test's PATH ($(PATH=$SMOKE_PATH command -v "$tool")); it must not be"
        exit 1
    fi
done
install_start=$SECONDS
PATH=$SMOKE_PATH "$WORK/venv/bin/python" -m pip install --quiet --only-binary=:all: "$WHEEL"
echo "wheel: installed with its dependencies in $((SECONDS - install_start)) s"

echo "== wheel: smoke test"
# From an empty folder, so that nothing of the source tree can be imported by accident.
mkdir "$WORK/run"
cd "$WORK/run"
smoke() { env -u PYTHONPATH PATH="$SMOKE_PATH" "$@"; }
smoke python - <<'EOF'
import pathlib
import fastervoxelpose
from fastervoxelpose import _core

site = pathlib.Path(fastervoxelpose.__file__).resolve().parent
assert "site-packages" in site.parts, f"imported from {site}, not from the installed wheel"
assert pathlib.Path(_core.__file__).resolve().parent == site
print(f"import: fastervoxelpose {fastervoxelpose.__version__} from {site}, "
      f"{fastervoxelpose.get_num_threads()} core threads")
EOF
smoke fastervoxelpose bench volume --repeats 3
DATA=$ROOT/../shared/data/pose2sim_balancing
if [ -d "$DATA" ]; then
    smoke fastervoxelpose infer --rig "$DATA/S00_Calibration/Calib_qualisys.toml" \
        --keypoints "$DATA/S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial/pose" \
        --skeleton body25b --model shelf --out "$WORK/run/poses.jsonl" --max-frames 5 --threads 1
    lines=$(wc -l < "$WORK/run/poses.jsonl")
    [ "$lines" -ge 1 ] || { echo "wheel: infer wrote no poses"; exit 1; }
else
    echo "wheel: $DATA not found, infer smoke test skipped"
fi
echo "wheel: build, install and smoke test passed in $((SECONDS - start)) s"
