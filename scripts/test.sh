#!/usr/bin/env bash
# Installs everything the test suite needs (Python test extras; headless Chromium for the
# browser-viewer tests; Xvfb for the napari test) and runs the whole suite, after
# `igavox warmup` has compiled the numba kernels (once per machine and Python: the same
# per-user cache as the quick start's commands). `.ci/run` runs exactly this script.
set -euo pipefail
cd "$(dirname "$0")/.."

apt_pkgs=()
command -v chromium >/dev/null 2>&1 || apt_pkgs+=(chromium)
command -v Xvfb >/dev/null 2>&1 || apt_pkgs+=(xvfb libgl1-mesa-dri libglx-mesa0 libxkbcommon-x11-0
  libxcb-icccm4 libxcb-image0 libxcb-keysyms1 libxcb-randr0 libxcb-render-util0 libxcb-xinerama0
  libxcb-xfixes0 libxcb-shape0 libxcb-cursor0 libdbus-1-3)
if [ ${#apt_pkgs[@]} -gt 0 ]; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${apt_pkgs[@]}" >/dev/null
  else
    echo "scripts/test.sh: ${apt_pkgs[*]} missing and cannot be installed here (need root + apt-get)" >&2
  fi
fi

# Reinstalling igavox gives its files new times, which makes numba recompile every kernel:
# when the installed igavox is this checkout's code (the quick start's `pip install .`),
# only the test requirements are installed.
if python3 scripts/installed_is_checkout.py; then
  python3 scripts/installed_is_checkout.py --requirements test > .test-requirements.txt
  python3 -m pip install -q --disable-pip-version-check -r .test-requirements.txt
  rm -f .test-requirements.txt
else
  # setuptools copies the package into build/ and never removes what a later checkout
  # deleted: a stale build/ from an earlier install would put old modules beside the new
  rm -rf build
  python3 -m pip install -q --disable-pip-version-check ".[test]"
fi
# the test suite runs the installed igavox, not src/ (one install, one kernel cache)
python3 -m igavox warmup
# one pytest worker per core (at most 4: each may start a Chromium and its own threads);
# a test file stays on one worker, so its module fixtures (servers, browsers) are built once
jobs=$(python3 -c "import os; print(max(1, min(4, len(os.sched_getaffinity(0)))))")
python3 -m pytest -q -p no:cacheprovider -n "$jobs" --dist loadfile "$@"
