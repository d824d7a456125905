#!/usr/bin/env bash
# Regenerates the model that ships in models/default/ (used by `diverwatch demo`), reproducibly:
# a fixed-seed simulated dataset (SYNTHETIC), a fixed-seed split by diver and training. Release
# build: training is about 10x faster than in the debug profile.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
cargo build --release --quiet
BIN="$CARGO_TARGET_DIR/release/diverwatch"
DATA="$CACHE/data"
mkdir -p "$DATA"
# Seeds 1000-1044: the training divers. Evaluation uses other seeds (see scripts/bench.sh).
[ -f "$DATA/paper.mcap" ] || "$BIN" dataset --recordings 45 --divers 2 --duration 90 --seed 1000 --stride 5 --out "$DATA/paper.mcap"
"$BIN" train --model cnn_cw --layout trans --data "$DATA/paper.mcap" --seed 0 --epochs 30 --out models/default/cnn_cw-trans
