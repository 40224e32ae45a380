#!/usr/bin/env bash
# Debian's ParaView with its Python (pvpython) and a virtual X server (xvfb-run), for
# `make pictures` and tests/test_paraview.py. About 180 packages; root or sudo.
set -euo pipefail
PACKAGES=(paraview python3-paraview xvfb xauth)
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${PACKAGES[@]}"
