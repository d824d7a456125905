#!/usr/bin/env bash
# The test command of the README (and of CI): set up, then run every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
export DIVERWATCH_PYTHON="${DIVERWATCH_PYTHON:-$CACHE/venv/bin/python}"
bash scripts/setup.sh
cargo test --workspace --quiet "$@"
