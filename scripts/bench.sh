#!/usr/bin/env bash
# The paper's Table 1 protocol on a simulated dataset of the paper's size (SYNTHETIC), in a
# release build; writes out/bench.json. The README's table comes from this run.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
cargo build --release --quiet
BIN="$CARGO_TARGET_DIR/release/diverwatch"
DATA="$CACHE/data"
mkdir -p "$DATA" out
[ -f "$DATA/paper.mcap" ] || "$BIN" dataset --recordings 45 --divers 2 --duration 90 --seed 1000 --stride 5 --out "$DATA/paper.mcap"
"$BIN" bench --data "$DATA/paper.mcap" "$@" --json out/bench.json
