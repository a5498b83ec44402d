#!/usr/bin/env bash
# Idempotent set-up: system packages (libusb for Open3D, the venv module where the distribution
# ships it separately), a Python 3.11 venv in .venv, the CPU build of torch (never a CUDA build),
# then this package with its test extras (editable).
# Re-running it is cheap: the pip steps are skipped while pyproject.toml and this script are unchanged.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

log() { echo "[setup] $*" >&2; }

apt_install() {
    if ! command -v apt-get >/dev/null 2>&1; then
        log "error: need the system package(s) $* but apt-get is not available"
        return 1
    fi
    local SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    log "installing system package(s): $*"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$@" >/dev/null
}

# 1. libusb-1.0 (Open3D's shared library links against it).
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    apt_install libusb-1.0-0
fi

# 2. The virtual environment.
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
    if command -v python3.11 >/dev/null 2>&1; then PY=python3.11; else PY=python3; fi
fi
if [ ! -x .venv/bin/python ]; then
    log "creating .venv with $PY ($($PY --version 2>&1))"
    if ! "$PY" -m venv .venv; then
        # Debian/Ubuntu ship the venv module (ensurepip) as its own package
        rm -rf .venv
        apt_install "$("$PY" -c 'import sys; print("python%d.%d-venv" % sys.version_info[:2])')"
        "$PY" -m venv .venv
    fi
fi
VPY=.venv/bin/python

STAMP=.venv/.mvss-setup-stamp
WANT="$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$WANT" ] && "$VPY" -c "import torch, mvss_geo, odometry" 2>/dev/null; then
    log "up to date (.venv)"
    exit 0
fi

# 3. torch 2.13.0, CPU build, FIRST: so that resolving the package below never pulls a CUDA build.
#    A local wheel (PIP_FIND_LINKS, /opt/wheels) if there is one, else PyTorch's CPU index.
TORCH_ARGS=("torch==2.13.0" "--index-url" "https://download.pytorch.org/whl/cpu"
            "--extra-index-url" "https://pypi.org/simple")
for d in ${PIP_FIND_LINKS:-} /opt/wheels; do
    for whl in "$d"/torch-2.13.0+cpu-*.whl; do
        if [ -f "$whl" ]; then TORCH_ARGS=("$whl"); break 2; fi
    done
done
if ! "$VPY" -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') and torch.version.cuda is None else 1)" 2>/dev/null; then
    log "installing torch: ${TORCH_ARGS[0]}"
    "$VPY" -m pip install -q "${TORCH_ARGS[@]}"
fi
"$VPY" -c "import torch, sys; sys.exit(0 if torch.version.cuda is None else 'torch is a CUDA build: ' + torch.__version__)"

# 4. The package and its test tools.
log "installing mvss-geo (editable) with test extras"
"$VPY" -m pip install -q -e ".[test]"
"$VPY" -c "import open3d, torch, mvss_geo, odometry" || { log "import check failed"; exit 1; }
echo "$WANT" > "$STAMP"
log "done: $("$VPY" -c 'import torch; print("torch", torch.__version__)')"
