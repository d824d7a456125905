#!/usr/bin/env bash
# Release and debug builds behave the same on bad inputs (issue 14). Both builds run
#  1. the bad-input tests (every crate's own tests, poisoned times among them, and the integration
#     tests of forged and hostile Zenoh messages, hostile files and MCAP, limits and floods,
#     configuration, metrics, the short fuzzing pass, the topside's connection bounds, recordings
#     served and sliced in bounded memory), the same assertions in each build;
#  2. every fuzzing target on the same inputs: no panic in either, and the same depth reached
#     (messages each stage produced, by kind), which differs if any input is decoded or acted on
#     differently.
# The release profile keeps overflow checks (Cargo.toml), so an overflow cannot wrap silently in
# one build and panic in the other. Not in CI's time budget: a release build of the workspace
# takes about as long as the set-up's build.
#
#   bash scripts/release_parity.sh          # 20 000 fuzzing inputs per target
#   bash scripts/release_parity.sh 100000
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
export DIVERWATCH_PYTHON="${DIVERWATCH_PYTHON:-$CACHE/venv/bin/python}"
inputs="${1:-20000}"
tests=(--workspace --lib --test hardening_files --test hardening_limits --test hardening_zenoh --test config --test metrics --test fuzz --test topside --test logs)
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT

for profile in debug release; do
  flag=()
  [ "$profile" = release ] && flag=(--release)
  echo "== $profile: bad-input tests"
  cargo test --quiet "${flag[@]}" "${tests[@]}"
  cargo build --quiet "${flag[@]}"
  echo "== $profile: diverwatch fuzz --inputs $inputs"
  "$CARGO_TARGET_DIR/$profile/diverwatch" fuzz --inputs "$inputs" --crashes "$out/crashes-$profile" --json "$out/fuzz-$profile.json"
done

"$DIVERWATCH_PYTHON" - "$out/fuzz-debug.json" "$out/fuzz-release.json" <<'EOF'
import json, sys
debug, release = (json.load(open(p)) for p in sys.argv[1:3])
same = True
for d, r in zip(debug["targets"], release["targets"]):
    keys = ("target", "inputs", "panics", "reached")
    a, b = ({k: t[k] for k in keys} for t in (d, r))
    ok = a == b
    same &= ok
    print(f"{d['target']:<14} {'same' if ok else 'DIFFERENT'}: {d['inputs']} inputs, panics {d['panics']} / {r['panics']}, "
          f"{d['seconds']:.1f} s / {r['seconds']:.1f} s (debug / release)")
    if not ok:
        print(f"  debug   {a}\n  release {b}")
same &= len(debug["targets"]) == len(release["targets"])
print("release and debug behave the same" if same else "release and debug DIFFER")
sys.exit(0 if same else 1)
EOF
