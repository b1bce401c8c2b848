#!/usr/bin/env bash
# Set up sushi-prt on Debian/Ubuntu: a libLLVM Dr.Jit can use, a virtual environment at .venv
# with the project installed editable (with its test dependencies and the bake farm's Ray, the
# farm extra). Idempotent; run as root on a fresh machine (apt-get is used only for what is
# missing).
set -euo pipefail
cd "$(dirname "$0")/.."

say() { printf 'setup: %s\n' "$*"; }
fail() { printf 'setup: error: %s\n' "$*" >&2; exit 1; }

have_llvm() {
  # Dr.Jit 1.5's llvm backend needs libLLVM >= 16 (14/15 abort with "Cannot select ... fminimum").
  local f v
  for f in /usr/lib/*-linux-gnu/libLLVM*.so* /usr/lib64/libLLVM*.so* /usr/lib/llvm-*/lib/libLLVM*.so* \
           /usr/lib/libLLVM*.so* /usr/local/lib/libLLVM*.so*; do
    [ -e "$f" ] || continue
    v=$(basename "$f" | sed -nE 's/^libLLVM[-.]?(so\.)?([0-9]+).*/\2/p')
    [ -n "$v" ] && [ "$v" -ge 16 ] && return 0
  done
  return 1
}

apt_install() {
  if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
    fail "need the Debian packages: $* — install them (as root: apt-get install $*) and re-run"
  fi
  say "apt-get install $*"
  if [ -z "${SUSHI_PRT_APT_UPDATED:-}" ]; then
    DEBIAN_FRONTEND=noninteractive apt-get update -qq || fail "apt-get update failed"
    export SUSHI_PRT_APT_UPDATED=1
  fi
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >/dev/null \
    || fail "apt-get install $* failed"
}

if ! have_llvm; then
  apt_install libllvm19
  have_llvm || fail "no libLLVM >= 16 after installing libllvm19; set DRJIT_LIBLLVM_PATH to one"
fi

PYTHON=${PYTHON:-python3}
command -v "$PYTHON" >/dev/null || apt_install python3
if [ ! -x .venv/bin/python ]; then
  if ! "$PYTHON" -m venv .venv 2>/dev/null; then
    rm -rf .venv
    apt_install python3-venv
    "$PYTHON" -m venv .venv || fail "cannot create a virtual environment with $PYTHON"
  fi
fi

stamp=.venv/.sushi-prt-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  say "installing sushi-prt and its dependencies into .venv"
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -e '.[test,farm]'
  touch "$stamp"
fi
# The Khronos glTF-Validator (npm package gltf-validator, pinned in tools/gltf/package-lock.json)
# checks export's scene.glb in the tests; Debian's nodejs and npm when node is missing.
command -v node >/dev/null && command -v npm >/dev/null || apt_install nodejs npm
gltf_stamp=tools/gltf/node_modules/.sushi-prt-installed
if [ ! -f "$gltf_stamp" ] || [ tools/gltf/package-lock.json -nt "$gltf_stamp" ]; then
  say "installing the glTF validator (npm ci in tools/gltf)"
  (cd tools/gltf && npm ci --no-audit --no-fund --loglevel=error) \
    || fail "npm ci in tools/gltf failed (needs the npm registry)"
  touch "$gltf_stamp"
fi
rc=0; node tools/gltf/validate.mjs >/dev/null 2>&1 || rc=$?  # no argument: usage, status 2
[ "$rc" -eq 2 ] || fail "node cannot run tools/gltf/validate.mjs (node $(node --version 2>&1); ES modules need node >= 14)"

# The viewer: Debian's chromium (headless, SwiftShader's WebGL2), driven by Playwright's Python
# package (in the test extra; its own browser download is not used), and three.js from npm
# (pinned in tools/viewer/package-lock.json), copied into the package by scripts/vendor_viewer.py.
[ -x /usr/bin/chromium ] || [ -n "${SUSHI_PRT_CHROMIUM:-}" ] || apt_install chromium fonts-liberation
if [ -f tools/viewer/package-lock.json ]; then
  viewer_stamp=tools/viewer/node_modules/.sushi-prt-installed
  if [ ! -f "$viewer_stamp" ] || [ tools/viewer/package-lock.json -nt "$viewer_stamp" ]; then
    say "installing the viewer's npm packages (npm ci in tools/viewer)"
    (cd tools/viewer && npm ci --no-audit --no-fund --loglevel=error) \
      || fail "npm ci in tools/viewer failed (needs the npm registry)"
    touch "$viewer_stamp"
  fi
  if [ -f scripts/vendor_viewer.py ]; then
    .venv/bin/python scripts/vendor_viewer.py || fail "scripts/vendor_viewer.py failed"
  fi
fi

.venv/bin/python -c "import sushi_prt.base.backend as b; b.mitsuba()" \
  || fail "sushi-prt is installed but Mitsuba/Dr.Jit cannot start (see the message above)"
say "ready (.venv)"
