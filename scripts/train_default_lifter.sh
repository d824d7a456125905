#!/usr/bin/env bash
# Regenerates the lifters that ship in models/default/ (lifter-centred, lifter-causal) and the
# figures of the README's lifter section, reproducibly: fixed-seed simulated dives (SYNTHETIC),
# fixed training seeds. Seeds: training 5000-5029, validation 5900-5901, evaluation 6000-6004;
# the classifiers use 1000-1044 and the tests 6100-6104, so no lifter ever saw those divers.
#
#   bash scripts/train_default_lifter.sh            # the two shipped models (128 channels)
#   WIDE=1 bash scripts/train_default_lifter.sh     # also the 1024-channel centred comparison (slow)
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
# The debug profile builds dependencies (burn) optimised: training is as fast as in release.
cargo build --quiet -p diverwatch
BIN="$CARGO_TARGET_DIR/debug/diverwatch"
DATA="$CACHE/data/lifter"
OUT="${LIFTER_OUT:-out/lifter}"
mkdir -p "$DATA" "$OUT"
sim() { [ -f "$DATA/$1-$2.mcap" ] || "$BIN" simulate --seed "$2" --divers 2 --duration 90 --scenario trials --out "$DATA/$1-$2.mcap" >/dev/null; }
for s in $(seq 5000 5029); do sim train "$s"; done
for s in 5900 5901; do sim val "$s"; done
for s in $(seq 6000 6004); do sim test "$s"; done
TRAIN=("$DATA"/train-50[0-2]?.mcap)
VAL=("$DATA"/val-590?.mcap)
TEST=("$DATA"/test-600?.mcap)
EPOCHS="${EPOCHS:-20}"
STRIDE="${STRIDE:-3}"
# The acceleration loss (MPJPE + 1 x second-difference error): the pseudo-IMU reads the lifted
# poses' second differences, which MPJPE training alone leaves 6-7 times the true motion.
MOTION_WEIGHT="${MOTION_WEIGHT:-1}"
for v in centred causal; do
  "$BIN" lift train --data "${TRAIN[@]}" --validation "${VAL[@]}" --variant "$v" --channels 128 \
    --epochs "$EPOCHS" --stride "$STRIDE" --seed 0 --motion-weight "$MOTION_WEIGHT" --out "models/default/lifter-$v" | tee "$OUT/train-$v.txt"
done
MODELS=(models/default/lifter-centred models/default/lifter-causal)
if [ "${WIDE:-0}" = 1 ]; then
  # The VideoPose3D-width network against ours at the same training (data, schedule, epochs):
  # an epoch of the 1024-channel one takes 12-23 minutes here, of the 128-channel one 19-45 s.
  WIDE_EPOCHS="${WIDE_EPOCHS:-3}"
  for c in 1024 128; do
    "$BIN" lift train --data "${TRAIN[@]}" --validation "${VAL[@]}" --variant centred --channels "$c" \
      --epochs "$WIDE_EPOCHS" --stride "$STRIDE" --seed 0 --out "$OUT/lifter$c-centred-e$WIDE_EPOCHS" | tee "$OUT/train$c-centred-e$WIDE_EPOCHS.txt"
    MODELS+=("$OUT/lifter$c-centred-e$WIDE_EPOCHS")
  done
fi
"$BIN" lift eval --model "${MODELS[@]}" --data "${TEST[@]}" --json "$OUT/eval.json" | tee "$OUT/eval.txt"
"$BIN" lift bench --model "${MODELS[@]}" --data "${TEST[0]}" | tee "$OUT/bench.txt"
