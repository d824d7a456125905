#!/usr/bin/env bash
# The README's main command: set up a fresh machine, then run the demo dive.
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
bash scripts/setup.sh
# The dashboard on http://127.0.0.1:8080 stays up after the dive until Ctrl-C.
exec "$CARGO_TARGET_DIR/debug/diverwatch" demo --http 127.0.0.1:8080 "$@"
