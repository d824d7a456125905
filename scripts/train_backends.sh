#!/usr/bin/env bash
# Seconds per training epoch on each burn backend against PyTorch (issue 16, item 1), in one run
# on one machine: `diverwatch bench-train` from a build with the `ndarray` and `tch` features (the
# dev profile: burn and every other dependency optimised at opt-level 2, as `cargo build` makes
# it), then scripts/torch_epoch.py on the same shapes. Both libtorch (burn-tch's) and the PyTorch
# reference come from PyPI's torch 2.9.0, the version tch 0.22 is built for, installed into
# $DIVERWATCH_CACHE/venv-torch-2.9.0 (about 7 GB: PyPI's Linux wheel depends on the CUDA
# libraries). Nothing else needs it; the default build has neither feature.
#
#   scripts/train_backends.sh [OUT_DIR]     # env: EPOCHS (3), WINDOWS (2048), CLIPS (2048)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
out=${1:-$root/docs/train-backends}
EPOCHS=${EPOCHS:-3}
WINDOWS=${WINDOWS:-2048}
CLIPS=${CLIPS:-2048}
ALL=cnn,cnn_cw,cnn_lstm_dn,cnn_lstm_lw,transformer,lifter128,lifter1024
# ndarray takes 9 to 15 times flex's epoch: the small networks only.
NDARRAY_MODELS=cnn,cnn_cw,cnn_lstm_lw,lifter128
mkdir -p "$out"
venv="$CACHE/venv-torch-2.9.0"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c 'import torch' 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet torch==2.9.0 numpy
fi
# torch-sys finds libtorch through the `python` first on PATH; the binary through LD_LIBRARY_PATH.
(cd "$root" && PATH="$venv/bin:$PATH" LIBTORCH_USE_PYTORCH=1 cargo build --quiet --features ndarray,tch)
torch_lib=$("$venv/bin/python" -c 'import torch, os; print(os.path.join(os.path.dirname(torch.__file__), "lib"))')
bench() { LD_LIBRARY_PATH="$torch_lib" "$CARGO_TARGET_DIR/debug/diverwatch" bench-train --epochs "$EPOCHS" --windows "$WINDOWS" --clips "$CLIPS" "$@"; }
bench --models "$ALL" --backends flex,libtorch --json "$out/burn.json" | tee "$out/burn.txt"
bench --models "$NDARRAY_MODELS" --backends ndarray --json "$out/burn-ndarray.json" | tee "$out/burn-ndarray.txt"
"$venv/bin/python" "$root/scripts/torch_epoch.py" --models "$ALL" --epochs "$EPOCHS" --windows "$WINDOWS" --clips "$CLIPS" \
    --threads "$(nproc)" --json > "$out/pytorch.jsonl" 2> >(tee "$out/pytorch.txt" >&2)
echo "wrote $out: burn.json, burn-ndarray.json, pytorch.jsonl"
