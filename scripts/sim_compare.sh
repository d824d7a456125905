#!/usr/bin/env bash
# Native TSF and MiniRocket against aeon 1.6 on the same SIMULATED windows (issue 16, item 4):
# the split by diver of the Table 1 dataset (scripts/bench.sh's paper.mcap: 45 simulated trial
# recordings x 2 divers x 90 s), its training and test windows exported as .ts files by
# `diverwatch bench --export-ts`, then scripts/uea_compare.sh on them: both sides train on the
# same training divers' windows and are scored on the same held-out divers'.
#
#   scripts/sim_compare.sh [DIR [LAYOUT ...]]     # LAYOUT: trans (default), rot, both, cues, limbs
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
dir=${1:-$(mktemp -d)}
shift || true
layouts=("$@")
[ ${#layouts[@]} -gt 0 ] || layouts=(trans)
mkdir -p "$dir"
(cd "$root" && cargo build --release --quiet)
BIN="$CARGO_TARGET_DIR/release/diverwatch"
DATA="$CACHE/data"
mkdir -p "$DATA"
[ -f "$DATA/paper.mcap" ] || "$BIN" dataset --recordings 45 --divers 2 --duration 90 --seed 1000 --stride 5 --out "$DATA/paper.mcap"
problems=()
for layout in "${layouts[@]}"; do
    "$BIN" bench --data "$DATA/paper.mcap" --layouts "$layout" --export-ts "$dir"
    problems+=("DiverSim${layout^}")
done
exec bash "$root/scripts/uea_compare.sh" "$dir" "${problems[@]}"
