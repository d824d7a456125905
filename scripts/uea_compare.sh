#!/usr/bin/env bash
# Native TSF and MiniRocket against aeon 1.6 on the same UEA / UCR TRAIN / TEST split.
#
#   scripts/uea_compare.sh [DIR [PROBLEM ...]]
#
# DIR receives the .ts files (default: a temporary directory); PROBLEM defaults to
# BasicMotions, and may name any equal-length classification problem that aeon ships
# (ArrowHead, GunPoint, ItalyPowerDemand, OSULeaf, ...).
# Creates $HOME/.cache/diverwatch/venv-aeon with aeon==1.6.0 from PyPI if missing, runs
# scripts/uea_basicmotions.py (aeon's figures, and the .ts files copied out of the aeon
# package), then the ignored `uea_basicmotions` test of diverwatch-models in the release
# profile (ours), and prints both JSONs and the ratios of our times to aeon's.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
venv=${DIVERWATCH_AEON_VENV:-$HOME/.cache/diverwatch/venv-aeon}
dir=${1:-$(mktemp -d)}
shift || true
problems=("$@")
[ ${#problems[@]} -gt 0 ] || problems=(BasicMotions)
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$HOME/.cache/diverwatch/target}

if ! "$venv/bin/python" -c 'import aeon, sys; sys.exit(aeon.__version__ != "1.6.0")' 2>/dev/null; then
    echo "setting up $venv (aeon 1.6.0)" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet aeon==1.6.0
fi

echo "building the native side (release) ..." >&2
(cd "$root" && cargo test --release -q -p diverwatch-models --test native --no-run)

for problem in "${problems[@]}"; do
    echo "$problem: aeon ..." >&2
    aeon_json=$("$venv/bin/python" "$root/scripts/uea_basicmotions.py" "$dir" "$problem" | tail -n 1)

    echo "$problem: diverwatch ..." >&2
    ours_json=$(cd "$root" && DIVERWATCH_UEA_DIR="$dir" DIVERWATCH_UEA_PROBLEM="$problem" \
        cargo test --release -q -p diverwatch-models --test native -- --ignored --exact uea_basicmotions --nocapture \
        | sed -n 's/^DIVERWATCH_UEA_JSON //p')
    if [ -z "$ours_json" ]; then
        echo "$problem: the native comparison printed nothing" >&2
        exit 1
    fi

    "$venv/bin/python" - "$problem" "$aeon_json" "$ours_json" <<'PY'
import json, sys
problem, aeon, ours = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
print(f"== {problem}")
print("aeon      ", json.dumps(aeon))
print("diverwatch", json.dumps(ours))
print(f"{'model':<11}{'acc aeon':>9}{'acc ours':>9}{'fit aeon s':>11}{'fit ours s':>11}{'fit ratio':>10}"
      f"{'pred aeon s':>12}{'pred ours s':>12}{'pred ratio':>11}")
for m in ("tsf", "minirocket"):
    a, o = aeon[m], ours[m]
    print(f"{m:<11}{a['accuracy']:>9.3f}{o['accuracy']:>9.3f}{a['fit_s']:>11.3f}{o['fit_s']:>11.3f}"
          f"{o['fit_s'] / a['fit_s']:>10.2f}{a['predict_s']:>12.4f}{o['predict_s']:>12.4f}"
          f"{o['predict_s'] / a['predict_s']:>11.2f}")
print("ratio = ours / aeon (below 1: ours faster)")
PY
done
