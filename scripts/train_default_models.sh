#!/usr/bin/env bash
# Regenerates the models that ship in models/default/, reproducibly: fixed-seed simulated
# datasets (SYNTHETIC), a fixed-seed split by diver and training. Release build: training is
# several times faster than in the debug profile.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
cargo build --release --quiet
BIN="$CARGO_TARGET_DIR/release/diverwatch"
DATA="$CACHE/data"
mkdir -p "$DATA"
# Training seeds: 1000-1044 (the paper's layout baseline), 2000-2059 (dives), 3000-3039 (trials).
# Evaluation uses seeds far from these: 700000+ tuning, 900000+ the default and CI gate,
# 5000000+ the report range (README).

# The paper's layout (baseline of Table 1): trial windows, translational channels.
[ -f "$DATA/paper.mcap" ] || "$BIN" dataset --recordings 45 --divers 2 --duration 90 --seed 1000 --stride 5 --out "$DATA/paper.mcap"
"$BIN" train --model cnn_cw --layout trans --data "$DATA/paper.mcap" --seed 0 --epochs 30 --out models/default/cnn_cw-trans
"$BIN" calibrate --model models/default/cnn_cw-trans --data "$DATA/paper.mcap"

# The default (issue 13): data like serving plus the posture cue. Continuous dives as `eval` runs
# them (3 divers, every hard negative, 180 s) and trials (many more stops, so many more limp rest
# poses), in the `cues` layout.
[ -f "$DATA/dive-cues.mcap" ] || "$BIN" dataset --scenario dive --recordings 60 --divers 3 --duration 180 --seed 2000 --stride 5 --layout cues --out "$DATA/dive-cues.mcap"
[ -f "$DATA/trials-cues.mcap" ] || "$BIN" dataset --scenario trials --recordings 40 --divers 3 --duration 180 --seed 3000 --stride 5 --layout cues --out "$DATA/trials-cues.mcap"
"$BIN" train --model cnn_cw --layout cues --data "$DATA/dive-cues.mcap" "$DATA/trials-cues.mcap" --seed 0 --epochs 8 --out models/default/cnn_cw-cues
"$BIN" calibrate --model models/default/cnn_cw-cues --data "$DATA/dive-cues.mcap" "$DATA/trials-cues.mcap"

# The default since the lean layout (issue 13): the same recipe in the `limbs` layout (the posture
# of the wrists and ankles only: 48 channels, so the channel-wise CNN fits the 0.2 ms budget).
[ -f "$DATA/dive-limbs.mcap" ] || "$BIN" dataset --scenario dive --recordings 60 --divers 3 --duration 180 --seed 2000 --stride 5 --layout limbs --out "$DATA/dive-limbs.mcap"
[ -f "$DATA/trials-limbs.mcap" ] || "$BIN" dataset --scenario trials --recordings 40 --divers 3 --duration 180 --seed 3000 --stride 5 --layout limbs --out "$DATA/trials-limbs.mcap"
"$BIN" train --model cnn_cw --layout limbs --data "$DATA/dive-limbs.mcap" "$DATA/trials-limbs.mcap" --seed 0 --epochs 8 --out models/default/cnn_cw-limbs
"$BIN" calibrate --model models/default/cnn_cw-limbs --data "$DATA/dive-limbs.mcap" "$DATA/trials-limbs.mcap"

# The camera path's default: the same dives, their 3D poses lifted from the simulated detector's
# 2D tracks by the shipped causal lifter (what a robot feeds the classifier).
[ -f "$DATA/dive-lifted-cues.mcap" ] || "$BIN" dataset --scenario dive --recordings 60 --divers 3 --duration 180 --seed 2000 --stride 5 --layout cues --lifter models/default/lifter-causal --out "$DATA/dive-lifted-cues.mcap"
"$BIN" train --model cnn_cw --layout cues --data "$DATA/dive-lifted-cues.mcap" --seed 0 --epochs 12 --out models/default/cnn_cw-cues-lifted
"$BIN" calibrate --model models/default/cnn_cw-cues-lifted --data "$DATA/dive-lifted-cues.mcap"

# ... and its lean form, trained on lifted dives and lifted trials (many more limp poses).
[ -f "$DATA/dive-lifted-limbs.mcap" ] || "$BIN" dataset --scenario dive --recordings 60 --divers 3 --duration 180 --seed 2000 --stride 5 --layout limbs --lifter models/default/lifter-causal --out "$DATA/dive-lifted-limbs.mcap"
[ -f "$DATA/trials-lifted-limbs.mcap" ] || "$BIN" dataset --scenario trials --recordings 40 --divers 3 --duration 180 --seed 3000 --stride 5 --layout limbs --lifter models/default/lifter-causal --out "$DATA/trials-lifted-limbs.mcap"
"$BIN" train --model cnn_cw --layout limbs --data "$DATA/dive-lifted-limbs.mcap" "$DATA/trials-lifted-limbs.mcap" --seed 0 --epochs 8 --out models/default/cnn_cw-limbs-lifted
"$BIN" calibrate --model models/default/cnn_cw-limbs-lifted --data "$DATA/dive-lifted-limbs.mcap" "$DATA/trials-lifted-limbs.mcap"
