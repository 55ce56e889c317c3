#!/usr/bin/env bash
# The whole test suite: setup (idempotent), Rust format check, clippy with -D warnings, Rust unit
# tests, pytest, then the wheel: built, installed in a fresh venv without Rust, smoke-tested
# (scripts/wheel_smoke.sh; SKIP_WHEEL_SMOKE=1 skips it locally). CI (.ci/run) calls exactly this script.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
echo "== cargo fmt --check"
cargo fmt --check
echo "== cargo clippy -D warnings"
cargo clippy --quiet --all-targets --features python -- -D warnings
cargo clippy --quiet --all-targets -- -D warnings
echo "== cargo test"
cargo test --release --quiet
echo "== pytest"
.venv/bin/python -m pytest -q "$@"
echo "== wheel"
bash scripts/wheel_smoke.sh
