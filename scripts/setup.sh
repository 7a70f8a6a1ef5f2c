#!/usr/bin/env bash
# Set up everything FunCanon needs on a fresh machine: Debian packages, .venv, pinned Python packages.
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
apt_packages=(libusb-1.0-0)   # open3d's runtime dependency
missing=()
for p in "${apt_packages[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi

PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for c in python3.11 python3; do
    if command -v "$c" >/dev/null && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then PY=$c; break; fi
  done
fi
[ -n "$PY" ] || { echo "setup: Python 3.11 is required (set PYTHON=...)" >&2; exit 1; }
[ -x .venv/bin/python ] || "$PY" -m venv .venv

# torch first, alone and pinned, so that no dependency can pull a CUDA build.
# Elsewhere than these machines set TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu for the CPU wheel.
if ! .venv/bin/python -c 'import torch, sys; sys.exit(torch.__version__.split("+")[0] != "2.13.0")' 2>/dev/null; then
  .venv/bin/pip install -q ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} torch==2.13.0
fi
.venv/bin/pip install -q -c constraints.txt -e ".[dev]"
.venv/bin/python - <<'PY'
import torch
if torch.version.cuda is not None:
    raise SystemExit(f"setup: torch {torch.__version__} is a CUDA build; FunCanon installs the CPU build")
print(f"setup: ok (torch {torch.__version__}, CPU build)")
PY
touch .venv/.installed
