#!/usr/bin/env bash
# Set up dcwm on a fresh Debian/Ubuntu machine: system libraries for headless MuJoCo rendering and video,
# then a virtual environment in .venv with the pinned, tested dependency set (constraints.txt).
set -euo pipefail
cd "$(dirname "$0")/.."

SYSTEM_PACKAGES=(libegl1 libgl1 libgl1-mesa-dri libosmesa6 libglib2.0-0)
if command -v apt-get >/dev/null 2>&1; then
  missing=()
  for pkg in "${SYSTEM_PACKAGES[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    echo "installing system packages: ${missing[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
  fi
fi

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
"$PYTHON" -c 'import sys; assert sys.version_info[:2] == (3, 11), f"dcwm is tested on Python 3.11, found {sys.version.split()[0]}"'
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
if [ ! -x .venv/bin/torchrun ]; then
  free_gb=$(df -Pk . | awk 'NR==2 {print int($4 / 1048576)}')
  if [ "$free_gb" -lt 10 ]; then echo "warning: .venv needs about 9 GB (CUDA torch); only ${free_gb} GB free here" >&2; fi
fi
.venv/bin/python -m pip install --quiet --upgrade "pip>=24"
# PyPI's Linux torch is the CUDA build (~4 GB); it also runs on the CPU.
# --no-cache-dir: the CUDA wheels would otherwise sit twice on disk (cache + venv), ~4 GB more at peak.
.venv/bin/python -m pip install --quiet --no-cache-dir -c constraints.txt -e ".[dev,peers]"
# d3rlpy (the iql and calql peers) without its requirements: it pins gymnasium==1.0.0, dcwm runs 1.4.0 (metaworld);
# the peers extra above brought the rest of what it needs (README "Peers"), but for the old gym it imports, also
# without its own (gym-notices would print a banner at every import; numpy and cloudpickle are here already).
.venv/bin/python -m pip install --quiet --no-deps -c constraints.txt gym==0.26.2 d3rlpy==2.8.1
.venv/bin/dcwm --help >/dev/null
echo "dcwm is installed in .venv (activate with: source .venv/bin/activate)"
