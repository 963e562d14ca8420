#!/usr/bin/env bash
# Installs everything the test suite needs (Python test extras, headless Chromium for the
# browser-viewer tests) and runs the whole suite. `.ci/run` runs exactly this script.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "scripts/test.sh: chromium is missing and cannot be installed here (need root + apt-get)" >&2
  fi
fi

python3 -m pip install -q --disable-pip-version-check -e ".[test]"
# numba compiles the kernels once; keep its cache inside the checkout
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.numba_cache}"
python3 -m pytest -q "$@"
