#!/usr/bin/env bash
# The test suite on Debian 13 (dolfinx 0.9.0, PETSc 3.22, OpenMPI 5), serially and under
# mpirun -n 2, against this working tree.
#
# On a Debian 13 machine it runs the suite directly. Elsewhere it builds, once, a Debian 13
# root with debootstrap (cached in $DEBIAN13_ROOT, default .cache/debian13, rebuilt when
# scripts/debian-packages.txt changes), bind-mounts the working tree at /src together with
# /proc, /sys, /dev, /dev/pts and /dev/shm, runs scripts/run-tests.sh inside with Debian 13's
# python3, and unmounts everything on exit, failure included.
set -euo pipefail
cd "$(dirname "$0")/.."
TREE=$(pwd)

if grep -q '^VERSION_CODENAME=trixie' /etc/os-release 2>/dev/null; then
  echo "debian13: this machine runs Debian 13; running the suite directly"
  exec make test test-full
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "debian13: needs root (debootstrap, chroot and mounts)" >&2
  exit 2
fi

ROOTFS=$(realpath -m "${DEBIAN13_ROOT:-.cache/debian13}")
MIRROR=${DEBIAN13_MIRROR:-http://deb.debian.org/debian}
mapfile -t PACKAGES < <(grep -v '^#' scripts/debian-packages.txt | grep -v '^$')
mapfile -t PYPI < <(grep -v '^#' scripts/python-packages-py313.txt | grep -v '^$')
KEY=$(printf '%s\n' "${PACKAGES[@]}" "${PYPI[@]}" | sha256sum | cut -c1-12)
HOST_PY=${HOST_PYTHON:-.venv/bin/python}  # downloads the PyPI wheels for the root's Python
STAMP="$ROOTFS/.solver-ready-$KEY"

MOUNTS=()
cleanup() {
  local i
  for ((i = ${#MOUNTS[@]} - 1; i >= 0; i--)); do
    umount "${MOUNTS[$i]}" 2>/dev/null || umount -l "${MOUNTS[$i]}" 2>/dev/null || true
  done
  MOUNTS=()
}
trap cleanup EXIT INT TERM

bind() {  # bind SOURCE TARGET-inside-root
  mkdir -p "$ROOTFS$2"
  mount --bind "$1" "$ROOTFS$2"
  MOUNTS+=("$ROOTFS$2")
}

system_mounts() {
  bind /proc /proc
  bind /sys /sys
  bind /dev /dev
  bind /dev/pts /dev/pts
  mkdir -p "$ROOTFS/dev/shm"
  mount -t tmpfs -o size=2g tmpfs "$ROOTFS/dev/shm"
  MOUNTS+=("$ROOTFS/dev/shm")
}

if [ ! -f "$STAMP" ]; then
  t0=$(date +%s)
  echo "debian13: building a Debian 13 root in $ROOTFS (once; about 2 minutes)"
  if ! command -v debootstrap >/dev/null 2>&1; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap
  fi
  rm -rf "$ROOTFS"
  mkdir -p "$(dirname "$ROOTFS")"
  debootstrap --variant=minbase trixie "$ROOTFS" "$MIRROR" > "$ROOTFS.debootstrap.log" 2>&1 || {
    tail -20 "$ROOTFS.debootstrap.log" >&2; exit 1; }
  cp /etc/resolv.conf "$ROOTFS/etc/resolv.conf" 2>/dev/null || true
  system_mounts
  chroot "$ROOTFS" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root \
    DEBIAN_FRONTEND=noninteractive bash -c \
    "apt-get update -qq && apt-get install -y -qq --no-install-recommends ${PACKAGES[*]}" \
    > "$ROOTFS.apt.log" 2>&1 || { tail -20 "$ROOTFS.apt.log" >&2; exit 1; }
  # the pinned PyPI wheels, fetched by the host (whose pip has the network set up) for the
  # root's Python 3.13 and unpacked into its site directory (a wheel is a zip archive)
  SITE="$ROOTFS/usr/local/lib/python3.13/dist-packages"
  mkdir -p "$SITE" "$ROOTFS.wheels"
  "$HOST_PY" -m pip download -q --disable-pip-version-check --no-deps --only-binary=:all: \
    --python-version 3.13 --platform manylinux_2_28_x86_64 -d "$ROOTFS.wheels" "${PYPI[@]}"
  for w in "$ROOTFS.wheels"/*.whl; do "$HOST_PY" -m zipfile -e "$w" "$SITE"; done
  cleanup
  touch "$STAMP"
  echo "debian13: root ready in $(( $(date +%s) - t0 )) s"
fi

system_mounts
bind "$TREE" /src
t0=$(date +%s)
chroot "$ROOTFS" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8 \
  PYTHONPATH=/src PYTHONDONTWRITEBYTECODE=1 bash -c \
  'cd /src && python3 -c "import dolfinx; print(\"debian13: dolfinx\", dolfinx.__version__)" &&
   scripts/run-tests.sh /usr/bin/python3'
echo "debian13: suite passed in $(( $(date +%s) - t0 )) s"
