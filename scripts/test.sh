#!/usr/bin/env bash
# The test command of the README (and of CI): set up, then run every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
export DIVERWATCH_PYTHON="${DIVERWATCH_PYTHON:-$CACHE/venv/bin/python}"
bash scripts/setup.sh
# Every checkout at a new path builds its own copies of the workspace's test binaries (hundreds
# of MB each, linking Zenoh and ONNX Runtime) into the shared target directory; drop those not
# rebuilt for two days so the disk does not fill. Only executables and incremental caches go:
# cargo relinks or recompiles what it still needs.
if [ -d "$CARGO_TARGET_DIR/debug/deps" ]; then
  find "$CARGO_TARGET_DIR/debug/deps" -maxdepth 1 -type f -mtime +2 -size +20M \
    ! -name '*.rlib' ! -name '*.rmeta' ! -name '*.so' ! -name '*.a' -delete || true
  find "$CARGO_TARGET_DIR/debug/incremental" -mindepth 1 -maxdepth 1 -type d -mtime +2 \
    -exec rm -rf {} + 2>/dev/null || true
fi
# The layout of the code is rustfmt's (rustfmt.toml), checked before anything is built.
cargo fmt --all -- --check
# Lints are checked before the tests build: clippy fails fast where a test build would take minutes.
cargo clippy --workspace --all-targets --quiet -- -D warnings
# Every test binary runs even after one fails (the run still fails): one flaky test must not hide
# the others' results.
cargo test --workspace --quiet --no-fail-fast "$@"
