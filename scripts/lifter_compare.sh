#!/usr/bin/env bash
# Lifters compared on held-out divers, one row per training recipe (the lifter issue's table):
# how much the training data, the receptive field and the 2D detector's noise matter, each
# row's training budget stated (clips x epochs). SYNTHETIC data throughout (the simulator).
#
#   bash scripts/lifter_compare.sh                 # every row (about 4 hours on 2 cores: 15-30 min
#                                                  # a row measured, trials120-f27-e20 about 75 min)
#   ROWS="trials120-f27-e5 trials30-f81-e20 trials30-f27-e20-w4" bash scripts/lifter_compare.sh
#
# A row is {trials|clean|dives}DIVES-fFRAMES-eEPOCHS[-wWEIGHT][-mMAGNITUDE][-bBONE][-vVELOCITY]: DIVES training trials
# (with the detector's noise, or without it) or continuous dives (3 divers x 180 s with every
# swimming style and hard negative and a stop, as `eval` simulates them, the detector's noise),
# receptive field FRAMES, EPOCHS epochs, acceleration
# loss weight WEIGHT (default 1, the shipped one), acceleration-magnitude loss weight MAGNITUDE
# (`lift train --magnitude-weight`, default 0, the shipped one), skeleton-prior weight BONE
# (`--bone-weight`: bone lengths and left / right symmetry, default 0) and velocity-loss weight
# VELOCITY (`--velocity-weight`, default 0).
#
# Seeds: training trials 5000-5119 (the shipped lifters use 5000-5029), noise-free training
# trials 5200-5229, training dives 5300-5359, validation 5900-5901 (trials, for every row),
# held-out trials 6000-6004 (the README's lifter
# table), held-out dives 6010-6014 (continuous dives with hard negatives and a stop, as `eval`
# runs), noise-free held-out trials 6020-6024. The classifiers use 1000-1044, the tests 6100-6104.
# Every row: causal variant (the robot's candidate: no latency), 128 channels, stride 3,
# seed 0, the shipped lifter's schedule (Adam 1e-3 decaying 0.95, batch 256); the first model is
# models/default/lifter-causal itself (30 trials, 27 frames, 20 epochs), beside the same recipe
# trained again (row trials30-f27-e20) on the trials the simulator makes today.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/lifter_env.sh
. scripts/lifter_env.sh
OUT="${LIFTER_OUT:-out/lifter-compare}"
DOCS="${LIFTER_DOCS:-docs/lifter-compare}"
mkdir -p "$DATA" "$OUT" "$DOCS"
ROWS="${ROWS:-trials30-f27-e20 trials120-f27-e5 trials30-f27-e20-w4 trials30-f27-e20-w2 trials30-f27-e20-m1 trials30-f81-e20 clean30-f27-e20 dives30-f27-e7 trials30-f27-e20-b1 trials30-f27-e20-v1 trials120-f27-e20}"

# sim NAME SEED [simulate flags]: one recording, made once.
sim() {
  local name="$1" seed="$2"
  shift 2
  [ -f "$DATA/$name-$seed.mcap" ] || "$BIN" simulate --seed "$seed" "$@" --out "$DATA/$name-$seed.mcap" >/dev/null
}
trials=(--divers 2 --duration 90 --scenario trials)
for s in $(seq 5000 5119); do sim train "$s" "${trials[@]}"; done
for s in 5900 5901; do sim val "$s" "${trials[@]}"; done
for s in $(seq 6000 6004); do sim test "$s" "${trials[@]}"; done
for s in $(seq 6010 6014); do sim test-dive "$s" --divers 3 --duration 180 --scenario dive; done
clean=(--config scripts/lifter_noise_free.toml --divers 2 --duration 90)
for s in $(seq 5200 5229); do sim clean-train "$s" "${clean[@]}"; done
for s in 5900 5901; do sim clean-val "$s" "${clean[@]}"; done
for s in $(seq 6020 6024); do sim clean-test "$s" "${clean[@]}"; done

train_files() { # first last [prefix]
  local prefix="${3:-train}"
  for s in $(seq "$1" "$2"); do echo "$DATA/$prefix-$s.mcap"; done
}
MODELS=(models/default/lifter-causal)
CLEAN_MODELS=(models/default/lifter-causal)
for row in $ROWS; do
  # ROW = {trials|clean|dives}{DIVES}-f{FRAMES}-e{EPOCHS}[-w{ACCELERATION}][-m{MAGNITUDE}][-b{BONE}][-v{VELOCITY}] (loss weights)
  if ! [[ "$row" =~ ^(trials|clean|dives)([0-9]+)-f([0-9]+)-e([0-9]+)(-w([0-9.]+))?(-m([0-9.]+))?(-b([0-9.]+))?(-v([0-9.]+))?$ ]]; then
    echo "lifter_compare: row $row is not {trials|clean|dives}DIVES-fFRAMES-eEPOCHS[-wWEIGHT][-mMAGNITUDE][-bBONE][-vVELOCITY]" >&2
    exit 2
  fi
  kind="${BASH_REMATCH[1]}" dives="${BASH_REMATCH[2]}" frames="${BASH_REMATCH[3]}" epochs="${BASH_REMATCH[4]}" weight="${BASH_REMATCH[6]:-1}" magnitude="${BASH_REMATCH[8]:-0}"
  bone="${BASH_REMATCH[10]:-0}" velocity="${BASH_REMATCH[12]:-0}"
  case "$kind" in
    trials) first=5000 prefix=train val=("$DATA"/val-590?.mcap) most=120 ;;
    clean) first=5200 prefix=clean-train val=("$DATA"/clean-val-590?.mcap) most=30 ;;
    dives) first=5300 prefix=train-dive val=("$DATA"/val-590?.mcap) most=60 ;;
  esac
  if [ "$dives" -lt 1 ] || [ "$dives" -gt "$most" ]; then
    echo "lifter_compare: row $row: $dives dives, more than this script simulates" >&2
    exit 2
  fi
  if [ "$kind" = dives ]; then
    for s in $(seq "$first" $((first + dives - 1))); do sim train-dive "$s" --divers 3 --duration 180 --scenario dive; done
  fi
  files=$(train_files "$first" $((first + dives - 1)) "$prefix")
  if [ ! -f "$OUT/$row/card.json" ]; then
    # shellcheck disable=SC2086 # one path per word
    "$BIN" lift train --data $files --validation "${val[@]}" --variant causal --channels 128 --frames "$frames" \
      --epochs "$epochs" --stride 3 --seed 0 --motion-weight "$weight" --magnitude-weight "$magnitude" --bone-weight "$bone" --velocity-weight "$velocity" --out "$OUT/$row" | tee "$OUT/train-$row.txt"
  fi
  if [ "$kind" = clean ]; then CLEAN_MODELS+=("$OUT/$row"); else MODELS+=("$OUT/$row"); fi
done
ALL=("${MODELS[@]}" "${CLEAN_MODELS[@]:1}")
echo "## held-out trials (seeds 6000-6004, the detector's noise)"
"$BIN" lift eval --model "${ALL[@]}" --data "$DATA"/test-600?.mcap --json "$DOCS/trials.json"
echo "## held-out dives (seeds 6010-6014, the detector's noise)"
"$BIN" lift eval --model "${ALL[@]}" --data "$DATA"/test-dive-601?.mcap --json "$DOCS/dives.json"
echo "## held-out trials without detector noise (seeds 6020-6024)"
"$BIN" lift eval --model "${CLEAN_MODELS[@]}" --data "$DATA"/clean-test-602?.mcap --json "$DOCS/noise-free.json"
for m in "${ALL[@]:1}"; do cp "$m/card.json" "$DOCS/card-$(basename "$m").json"; done
