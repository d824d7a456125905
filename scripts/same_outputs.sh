#!/usr/bin/env bash
# Before/after equality of the chain's outputs (issue 12): a refactoring of the stages must not
# change what they produce, byte for byte.
#
#   bash scripts/same_outputs.sh record DIR    # outputs of the binary built now, into DIR
#   bash scripts/same_outputs.sh compare DIR   # the same again, diffed against DIR
#
# What it runs, with the built `diverwatch` (DIVERWATCH_BIN overrides): `simulate` of a fixed
# dive and `replay` of it (printed output and the replay's MCAP), `eval --dives 5 --json` (and
# one dive through the lifter), `bench-chain` and `analyse` on the first 300 frames of
# vtest.avi (printed output, JSON and the analyse MCAP). Wall-clock figures (timings, seconds
# taken) are masked, with the spaces that align them; everything else must be identical. Run from anywhere; the commands run in
# the repository root because the default models are found relative to it.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
BIN="${DIVERWATCH_BIN:-$CARGO_TARGET_DIR/debug/diverwatch}"
VIDEO=/usr/share/doc/opencv-doc/examples/data/vtest.avi

usage() {
  echo "usage: $0 record DIR | compare DIR" >&2
  exit 2
}
[ $# -eq 2 ] || usage
mode=$1
ref=$2
case "$mode" in
  record) out=$ref; mkdir -p "$out" ;;
  compare) [ -d "$ref" ] || { echo "$ref: no reference outputs (run: $0 record $ref)" >&2; exit 2; }
           out=$(mktemp -d) ;;
  *) usage ;;
esac
[ -x "$BIN" ] || { echo "$BIN is missing: build it first (cargo build)" >&2; exit 2; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# Masks what depends on the wall clock and the scratch directory, reading stdin.
# $1: which command's output it is.
mask() {
  python3 -c '
import re, sys
kind, work = sys.argv[1], sys.argv[2]
num = re.compile(r"-?\d+(\.\d+)?|NaN|inf")
timed = False
for line in sys.stdin:
    line = line.replace(work, "$WORK")
    if kind == "replay":
        line = re.sub(r", in [0-9.]+ s$", ", in <s> s", line.rstrip("\n")) + "\n"
    elif kind == "bench-chain":
        if line.startswith("stage, per frame and diver"):
            timed = True
        elif line.startswith("goal:"):
            timed = False
            line = re.sub(r": (met|NOT MET)$", ": <verdict>", line.rstrip("\n")) + "\n"
        elif timed:
            line = line[:44] + re.sub(r"\s+", " ", num.sub("<ms>", line[44:])).rstrip() + "\n"
    elif kind == "analyse":
        if line.startswith("stage, per frame"):
            timed = True
        elif timed:
            line = line[:36] + re.sub(r"\s+", " ", num.sub("<ms>", line[36:])).rstrip() + "\n"
        else:
            line = re.sub(r", [0-9.]+ s$", ", <s> s", line.rstrip("\n")) + "\n"
    sys.stdout.write(line)
' "$1" "$work"
}

# A JSON report without its wall-clock fields: $1 file, then the keys to drop (top level and
# in every object of the `stages` list).
json_masked() {
  python3 -c '
import json, sys
v = json.load(open(sys.argv[1]))
drop = set(sys.argv[2:])
def strip(o):
    if isinstance(o, dict):
        return {k: strip(x) for k, x in o.items() if k not in drop}
    if isinstance(o, list):
        return [strip(x) for x in o]
    return o
print(json.dumps(strip(v), indent=1, sort_keys=True))
' "$@"
}

step() { echo "same_outputs: $*" >&2; }

step "simulate + replay"
"$BIN" simulate --seed 5 --duration 40 --stop-at 25 --out "$work/dive.mcap" | mask simulate >"$out/simulate.txt"
"$BIN" replay "$work/dive.mcap" --out "$work/replay.mcap" --verbose | mask replay >"$out/replay.txt"
(cd "$work" && sha256sum dive.mcap replay.mcap) >"$out/replay.sha256"

step "eval --dives 5"
"$BIN" eval --dives 5 --json "$work/eval.json" 2>/dev/null | mask eval >"$out/eval.txt"
json_masked "$work/eval.json" >"$out/eval.json"
step "eval --lifter (1 dive)"
"$BIN" eval --dives 1 --divers 2 --duration 60 --lifter models/default/lifter-centred --json "$work/eval-lifted.json" 2>/dev/null \
  | mask eval >"$out/eval-lifted.txt"
json_masked "$work/eval-lifted.json" >"$out/eval-lifted.json"

step "bench-chain"
"$BIN" bench-chain --duration 60 --json "$work/chain.json" | mask bench-chain >"$out/bench-chain.txt"
json_masked "$work/chain.json" median_ms p99_ms >"$out/bench-chain.json"

step "analyse vtest.avi (300 frames)"
"$BIN" analyse --source "$VIDEO" --input-size 512 --max-frames 300 --json "$work/analyse.json" --out "$work/analyse.mcap" 2>/dev/null \
  | mask analyse >"$out/analyse.txt"
json_masked "$work/analyse.json" median_ms p95_ms total_s wall_s >"$out/analyse.json"
(cd "$work" && sha256sum analyse.mcap) >"$out/analyse.sha256"

if [ "$mode" = record ]; then
  step "recorded into $out"
  exit 0
fi
if diff -ru "$ref" "$out"; then
  step "identical to $ref"
  rm -rf "$out"
else
  step "DIFFERENT from $ref (new outputs kept in $out)"
  exit 1
fi
