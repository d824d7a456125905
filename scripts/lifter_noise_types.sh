#!/usr/bin/env bash
# What each kind of 2D detector error costs the lifter, and what the swap guard (issue 15 item 2)
# gives back: the shipped lifters scored by `lift eval` on held-out trials whose detector is
# perfect except for one kind of error (scripts/lifter_noise/*.toml: swaps, outliers and missed
# frames at 10x the default rate, dropped joints at 3x, jitter at 1x), with --swap-guard off
# and on, beside a perfect detector and the default one.
# SYNTHETIC data throughout (the simulator).
#
#   bash scripts/lifter_noise_types.sh      # about 5 min on 2 cores
#
# Seeds: 6030-6034 for every row (the same divers and motion; only the detector differs), 2
# divers, 90 s, trials: a perfect detector (scripts/lifter_noise_free.toml), each kind of error
# alone, and the default detector (all of them at their default rates).
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/lifter_env.sh
. scripts/lifter_env.sh
DOCS="${LIFTER_DOCS:-docs/lifter-noise}"
# shellcheck disable=SC2206 # one model per word
MODELS=(${LIFTER_MODELS:-models/default/lifter-causal models/default/lifter-centred})
mkdir -p "$DATA" "$DOCS"
# kind=config ("" = the simulator's default detector)
kinds=("none=scripts/lifter_noise_free.toml")
for f in scripts/lifter_noise/*.toml; do kinds+=("$(basename "$f" .toml)=$f"); done
kinds+=("default=")
for k in "${kinds[@]}"; do
  kind="${k%%=*}" config="${k#*=}"
  for s in $(seq 6030 6034); do
    [ -f "$DATA/noise-$kind-$s.mcap" ] || "$BIN" simulate --seed "$s" --divers 2 --duration 90 --scenario trials ${config:+--config "$config"} --out "$DATA/noise-$kind-$s.mcap" >/dev/null
  done
done
for guard in off on; do
  for k in "${kinds[@]}"; do
    kind="${k%%=*}"
    echo "## $kind, --swap-guard $guard"
    "$BIN" lift eval --model "${MODELS[@]}" --data "$DATA"/noise-"$kind"-603?.mcap --swap-guard "$guard" --json "$DOCS/$kind-guard-$guard.json" 2>/dev/null
  done
done
