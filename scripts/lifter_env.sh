# Sourced by the lifter studies (scripts/lifter_compare.sh, scripts/lifter_noise_types.sh), from
# the repository root: the cache and target directories, the binary, and where their simulated
# recordings are kept. DIVERWATCH_BIN: a binary to use instead of building one (a copy keeps a
# long run apart from rebuilds of the checkout).
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CACHE/target}"
if [ -z "${DIVERWATCH_BIN:-}" ]; then cargo build --quiet; fi
BIN="${DIVERWATCH_BIN:-$CARGO_TARGET_DIR/debug/diverwatch}"
DATA="$CACHE/data/lifter"
