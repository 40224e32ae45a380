#!/usr/bin/env bash
# Idempotent, non-interactive set-up on Debian 12 or 13:
#   1. Debian's packages (dolfinx, gmsh, meshio, h5py, pytest, venv, OpenBLAS; Sphinx, MyST,
#      furo and MathJax for the documentation site), only if missing;
#   2. a virtual environment from Debian's interpreter with --system-site-packages;
#   3. the project, editable, with its dev tools (ruff, mypy), and the pinned PyPI packages of
#      scripts/python-packages.txt (the IPC Toolkit's ipctk).
# Usage: scripts/setup.sh [VENV]   (default .venv)
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${1:-.venv}
mapfile -t PACKAGES < <(cat scripts/debian-packages.txt scripts/docs-packages.txt |
                        grep -v '^#' | grep -v '^$')

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV from /usr/bin/python3 (with Debian's site packages)"
  /usr/bin/python3 -m venv --system-site-packages "$VENV"
fi
stamp="$VENV/.solver-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ scripts/debian-packages.txt -nt "$stamp" ] ||
   [ scripts/docs-packages.txt -nt "$stamp" ] || [ scripts/python-packages.txt -nt "$stamp" ] ||
   [ scripts/python-packages-py313.txt -nt "$stamp" ]; then
  echo "setup: installing the project (editable) with ruff and mypy"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-build-isolation -e ".[dev]"
  pins=scripts/python-packages.txt  # Python 3.13 has its own (python-packages-py313.txt)
  if "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info < (3, 13))'; then
    pins=scripts/python-packages-py313.txt
  fi
  grep -v '^#' "$pins" | grep -v '^$' |
    xargs "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps
  touch "$stamp"
fi
"$VENV/bin/python" -c "import dolfinx, solver; print(f'setup: dolfinx {dolfinx.__version__} ready in $VENV')"
