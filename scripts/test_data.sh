#!/usr/bin/env bash
# Real data for the perception tests, from package registries (never shipped, never imported):
#  - photos from Debian's `darknet` package (dog.jpg, person.jpg, ...), unpacked, not installed;
#  - nudenet 3.4.2's 320n.onnx, a trained YOLOv8n-format detector (AGPL-3.0: tests only).
# Idempotent; writes under .cache/testdata/. A missing registry leaves the tests to skip (or fail
# under CI=true, see tests/conftest.py).
set -uo pipefail
cd "$(dirname "$0")/.."
dest=.cache/testdata
mkdir -p "$dest"

if [ ! -f "$dest/darknet/dog.jpg" ]; then
  tmp=$(mktemp -d)
  if (cd "$tmp" && apt-get download -qq darknet >/dev/null 2>&1) \
     || { [ "$(id -u)" = 0 ] && apt-get update -qq >/dev/null 2>&1 && (cd "$tmp" && apt-get download -qq darknet >/dev/null 2>&1); }; then
    dpkg-deb -x "$tmp"/darknet_*.deb "$tmp/x" && mkdir -p "$dest/darknet" \
      && cp "$tmp"/x/usr/share/darknet/data/*.jpg "$dest/darknet/" && echo "test_data: darknet photos ready"
  else
    echo "test_data: could not download Debian's darknet package (photos); those tests will skip" >&2
  fi
  rm -rf "$tmp"
fi

if [ ! -f "$dest/nudenet/320n.onnx" ]; then
  tmp=$(mktemp -d)
  py=.venv/bin/python; [ -x "$py" ] || py=python3
  if "$py" -m pip download -q --no-deps nudenet==3.4.2 -d "$tmp" >/dev/null 2>&1; then
    mkdir -p "$dest/nudenet" && "$py" - "$tmp" "$dest/nudenet" <<'PY'
import glob, sys, zipfile
whl = glob.glob(sys.argv[1] + "/nudenet-3.4.2-*.whl")[0]
with zipfile.ZipFile(whl) as z, open(sys.argv[2] + "/320n.onnx", "wb") as out:
    out.write(z.read("nudenet/320n.onnx"))
PY
    echo "test_data: nudenet 320n.onnx ready"
  else
    echo "test_data: could not download nudenet 3.4.2 (real-weights decode test); it will skip" >&2
  fi
  rm -rf "$tmp"
fi
exit 0
