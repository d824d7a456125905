#!/usr/bin/env bash
# The camera path's classifier against the number of training dives (issue 13, item 3): the
# shipped recipe (cnn_cw, limbs layout, 8 epochs, seed 0, poses lifted by lifter-causal from the
# simulated detector's 2D tracks) on 1, 2, 4 and 8 chunks of 15 continuous dives plus 15 trial
# recordings, each scored on the same 40 held-out dives (seeds 6000000-6000039, never trained
# on). SYNTHETIC data throughout. About 2.5 hours on a 2-core machine (release build).
#   scripts/learning_curve.sh [OUT_DIR] [CHUNKS ...]     (default: $CACHE/learning-curve, 1 2 4 8)
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
OUT="${1:-$CACHE/learning-curve}"
shift || true
CHUNKS=("$@")
[ ${#CHUNKS[@]} -gt 0 ] || CHUNKS=(1 2 4 8)
cargo build --release --quiet
BIN="$CARGO_TARGET_DIR/release/diverwatch"
LIFTER=models/default/lifter-causal
mkdir -p "$OUT"
lifted() { # scenario seed recordings file
  [ -f "$OUT/$4" ] || "$BIN" dataset --scenario "$1" --recordings "$3" --divers 3 --duration 180 --seed "$2" --stride 5 --layout limbs --lifter "$LIFTER" --out "$OUT/$4"
}
lifted dive 6000000 40 test-dives.mcap
max=0
for k in "${CHUNKS[@]}"; do [ "$k" -gt "$max" ] && max=$k; done
for i in $(seq 0 $((max - 1))); do
  lifted dive $((2000 + 15 * i)) 15 "dives-$i.mcap"
  lifted trials $((3000 + 15 * i)) 15 "trials-$i.mcap"
done
for k in "${CHUNKS[@]}"; do
  files=()
  for i in $(seq 0 $((k - 1))); do files+=("$OUT/dives-$i.mcap" "$OUT/trials-$i.mcap"); done
  echo "== $((15 * k)) dives + $((15 * k)) trial recordings"
  "$BIN" train --model cnn_cw --layout limbs --data "${files[@]}" --seed 0 --epochs 8 --out "$OUT/model-$k"
  "$BIN" score --model "$OUT/model-$k" --data "$OUT/test-dives.mcap"
done
echo "== the shipped camera-path model"
"$BIN" score --model models/default/cnn_cw-limbs-lifted --data "$OUT/test-dives.mcap"
