#!/usr/bin/env bash
# The long fuzzing run (issue 14): every target of `diverwatch fuzz`, a million mutated inputs
# each by default, figures into docs/fuzz.json. Not in CI's time budget (CI runs the short pass,
# tests/fuzz.rs). Inputs that panic are written to fuzz-crashes/; an input that aborts the
# process instead (a huge allocation, a stack overflow) is found again with
#   diverwatch fuzz --target T --start <last progress count> --keep-current
#
#   bash scripts/fuzz.sh                 # every target, 10^6 inputs each
#   bash scripts/fuzz.sh 200000 stages   # fewer inputs, one target
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
inputs="${1:-1000000}"
shift || true
targets=()
for t in "$@"; do targets+=(--target "$t"); done
cargo build --quiet
mkdir -p docs
"$CARGO_TARGET_DIR/debug/diverwatch" fuzz --inputs "$inputs" "${targets[@]}" --json docs/fuzz.json
