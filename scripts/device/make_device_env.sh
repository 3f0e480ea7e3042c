#!/usr/bin/env bash
# `make device-env`: what a Jetson's Python environment looks like, made on this machine once and
# cached in .venv-device/ (git-ignored):
#   .venv-device/wheelhouse/  edgeflow's device wheel + the wheels of its device extras for Python 3.10
#                             (what `edgeflow device setup --wheelhouse` copies to an offline device)
#   .venv-device/python       a link to the Python 3.10 interpreter the loopback "device" uses
#   .venv-device/venv/        the loopback device's venv, made by the real `edgeflow device setup`
#                             path through a throwaway sshd (tests reuse it; ~1 min to make)
# Python 3.10 is what JetPack 6 ships; here it comes from $DEVICE_PYTHON, python3.10 on PATH or pyenv.
# No torch and no lerobot ever enter the wheelhouse (checked below). Quick when done (stamp file).
set -euo pipefail
cd "$(dirname "$0")/../.."

OUT=${DEVICE_ENV:-.venv-device}
STAMP="$OUT/.wheelhouse-done"
say() { printf '\033[1m[device-env]\033[0m %s\n' "$*"; }

find_python310() {
  local c
  for c in "${DEVICE_PYTHON:-}" python3.10 "$HOME"/.pyenv/versions/3.10*/bin/python3.10 /usr/bin/python3.10 /usr/local/bin/python3.10; do
    [ -n "$c" ] || continue
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys, venv, ensurepip; sys.exit(sys.version_info[:2] != (3, 10))' 2>/dev/null; then
      command -v "$c"; return 0
    fi
  done
  return 1
}

py=$(find_python310) || { say "Python 3.10 not found (the Jetson's Python): pyenv install 3.10.13, or set DEVICE_PYTHON=/path/to/python3.10"; exit 1; }
mkdir -p "$OUT"
ln -sfn "$py" "$OUT/python"
# The venv's own edgeflow is a wheel of src/ at the time it was made: when src/ has changed since, only
# that wheel is rebuilt and reinstalled (seconds), not the whole venv.
src_key() { { cat pyproject.toml; find src/edgeflow -name '*.py' -print0 | sort -z | xargs -0 sha256sum; } | sha256sum | cut -d' ' -f1; }
refresh_edgeflow() {
  local sstamp="$OUT/.src-done" skey
  skey=$(src_key)
  if [ -f "$sstamp" ] && [ "$(cat "$sstamp")" = "$skey" ]; then return 0; fi
  local b; b=$(mktemp -d)
  cp -r pyproject.toml README.md src "$b/"
  .venv/bin/python -m pip wheel -q --no-deps --no-build-isolation -w "$b/dist" "$b"
  "$OUT/venv/bin/python" -m pip install -q --no-deps --force-reinstall --no-index --disable-pip-version-check "$b"/dist/edgeflow-*.whl
  rm -rf "$b"
  echo "$skey" > "$sstamp"
  say "device venv: edgeflow reinstalled from the current src/"
}
make_venv() {
  local vstamp="$OUT/.venv-done"
  if [ -f "$vstamp" ] && [ "$(cat "$vstamp")" = "$key" ] && [ -x "$OUT/venv/bin/python" ]; then refresh_edgeflow; return 0; fi
  say "making the device venv $OUT/venv with the real device setup (loopback sshd, offline wheels)"
  rm -rf "$OUT/venv"
  .venv/bin/python -m edgeflow.remote.testing "$OUT/venv" --python "$py" --wheelhouse "$OUT/wheelhouse" \
    --workdir "$(pwd)/$OUT/device-work" >/dev/null
  echo "$key" > "$vstamp"
  src_key > "$OUT/.src-done"
  say "ready: $OUT/venv ($(du -sh "$OUT/venv" | cut -f1), no torch)"
}
# The wheelhouse depends only on the runtime dependencies and the device extras of pyproject.toml.
key=$(.venv/bin/python - <<'PY'
import hashlib, json, tomllib
p = tomllib.load(open("pyproject.toml", "rb"))["project"]
extras = p.get("optional-dependencies", {})
print(hashlib.sha256(json.dumps([p.get("dependencies"), extras.get("device"), extras.get("sensing")]).encode()).hexdigest())
PY
)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$key" ]; then
  make_venv
  exit 0
fi
say "downloading the device extras' wheels for $("$py" --version) into $OUT/wheelhouse (PyPI, once)"
build=$(mktemp -d)
trap 'rm -rf "$build"' EXIT
# Build the wheel from a copy so the shared work tree gets no build/ or egg-info.
cp -r pyproject.toml README.md src "$build/"
.venv/bin/python -m pip wheel -q --no-deps --no-build-isolation -w "$build/dist" "$build"
rm -rf "$OUT/wheelhouse.tmp" && mkdir -p "$OUT/wheelhouse.tmp"
whl=$(ls "$build"/dist/edgeflow-*.whl)
# `pip wheel`, not download: PyGObject (the sensing extra) is an sdist, built here once for 3.10.
# Pinned by requirements/device.lock (what `device setup --online` pins the device to as well).
"$py" -m pip wheel -q --disable-pip-version-check -c requirements/device.lock -w "$OUT/wheelhouse.tmp" "${whl}[device]" 2>&1 | grep -v "is ignored: it is neither" || true
test -n "$(ls "$OUT"/wheelhouse.tmp/onnxruntime-*.whl 2>/dev/null)" || { say "building the device wheelhouse failed (see above)"; exit 1; }
rm -f "$OUT"/wheelhouse.tmp/edgeflow-*.whl   # edgeflow's own wheel is built fresh by `device setup`
if ls "$OUT"/wheelhouse.tmp | grep -Eiq '^(torch|lerobot|mlflow)-'; then
  say "the device wheelhouse pulled torch/lerobot/mlflow: the device extra is no longer slim"; exit 1
fi
rm -rf "$OUT/wheelhouse" && mv "$OUT/wheelhouse.tmp" "$OUT/wheelhouse"
echo "$key" > "$STAMP"
say "ready: $OUT/wheelhouse ($(ls "$OUT/wheelhouse" | wc -l) wheels, $(du -sh "$OUT/wheelhouse" | cut -f1))"
make_venv
