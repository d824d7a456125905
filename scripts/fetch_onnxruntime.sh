#!/usr/bin/env bash
# Fetches the ONNX Runtime shared library that diverwatch-nn serves its networks with (through the
# `ort` crate's load-dynamic mode): the PyPI wheel onnxruntime==1.31.1, unpacked into the cache.
# The library needs only libc and libstdc++. Idempotent: skipped when the library is present.
# Prints the library's path last; point ORT_DYLIB_PATH at it to use another location.
set -euo pipefail

VERSION="1.31.1"
CACHE="${DIVERWATCH_CACHE:-$HOME/.cache/diverwatch}"
DEST="$CACHE/onnxruntime"
LIB="$DEST/onnxruntime/capi/libonnxruntime.so.$VERSION"

if [ ! -f "$LIB" ]; then
  PYTHON="$(command -v python3 || true)"
  [ -n "$PYTHON" ] || { echo "fetch_onnxruntime: python3 (with pip) is needed" >&2; exit 1; }
  mkdir -p "$DEST"
  WHEELS="$(mktemp -d "$DEST/wheel.XXXXXX")"
  trap 'rm -rf "$WHEELS"' EXIT
  echo "fetch_onnxruntime: downloading onnxruntime==$VERSION from PyPI" >&2
  "$PYTHON" -m pip download --quiet --disable-pip-version-check --no-deps \
    --only-binary=:all: "onnxruntime==$VERSION" -d "$WHEELS" >&2
  WHEEL="$(ls "$WHEELS"/onnxruntime-"$VERSION"-*.whl | head -n 1)"
  echo "fetch_onnxruntime: wheel sha256 $(sha256sum "$WHEEL" | cut -d' ' -f1)  $(basename "$WHEEL")" >&2
  # Only the shared libraries: the Python half of the wheel is of no use to us.
  "$PYTHON" - "$WHEEL" "$DEST" <<'PY'
import sys, zipfile
wheel, dest = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(wheel) as z:
    members = [m for m in z.namelist()
               if m.startswith("onnxruntime/capi/libonnxruntime") and ".so" in m]
    if not members:
        sys.exit("fetch_onnxruntime: no shared library inside " + wheel)
    z.extractall(dest, members)
PY
  [ -f "$LIB" ] || { echo "fetch_onnxruntime: $LIB missing after unpacking" >&2; exit 1; }
else
  echo "fetch_onnxruntime: already present" >&2
fi
echo "fetch_onnxruntime: library sha256 $(sha256sum "$LIB" | cut -d' ' -f1)" >&2
echo "$LIB"
