#!/usr/bin/env bash
# The README's main command: set up a fresh machine, then run the demo dive.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
bash scripts/setup.sh
exec "$CARGO_TARGET_DIR/debug/diverwatch" demo "$@"
