#!/usr/bin/env bash
# Set up everything drake_riskview needs, idempotently:
#   - Debian packages for headless rendering (EGL/Mesa), Open3D (libusb) and browser screenshots (chromium),
#   - a virtual environment in .venv with the CPU build of torch and the package with its extras.
# A second run with nothing changed returns in about a second.
# Usage: scripts/setup.sh            (source it or call it; prints the venv's python on success)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${RISKVIEW_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
TORCH_SPEC="${RISKVIEW_TORCH:-torch==2.13.0}"
APT_PKGS=(libegl1 libegl-mesa0 libgl1-mesa-dri libusb-1.0-0 libgomp1 chromium)

log() { echo "[setup] $*" >&2; }

# ---- Debian packages ---------------------------------------------------------------------------
missing=()
for p in "${APT_PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null; then
    log "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    log "MISSING Debian packages: ${missing[*]}"
    log "install them with: sudo apt-get install ${missing[*]}"
    log "(chromium is only needed for the screenshot test; EGL/Mesa for rendering; libusb for open3d)"
  fi
fi

# ---- virtual environment -----------------------------------------------------------------------
STAMP="$VENV/.riskview-setup-stamp"
want="$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1) $TORCH_SPEC"
if [[ -x "$VENV/bin/python" && -f "$STAMP" && "$(cat "$STAMP")" == "$want" ]]; then
  exit 0
fi
if [[ ! -x "$VENV/bin/python" ]]; then
  log "creating virtual environment $VENV"
  "$PY" -m venv "$VENV"
fi
log "installing $TORCH_SPEC (CPU build) and drake_riskview[dev,gpu,ray] into $VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
# torch first and pinned: a bare 'torch' requirement would pull a multi-GB CUDA build.
"$VENV/bin/python" -m pip install -q "$TORCH_SPEC"
# gsplat is installed for its pure-torch reference projection (used by tests); it has no CPU rasterizer.
# ray (~80 MB wheel, core only) is installed for the benchmark's Ray-vs-serial test (tests/test_experiments.py).
"$VENV/bin/python" -m pip install -q -e ".[dev,gpu,ray]" "$TORCH_SPEC"
echo "$want" > "$STAMP"
log "done"
