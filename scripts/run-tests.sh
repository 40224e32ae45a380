#!/usr/bin/env bash
# The test suite, serially and then under `mpirun -n 2`, with the interpreter given as $1.
# pytest's exit code is kept: any failure, or no test collected (exit 5), fails the script.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
shift || true
set -a; . ./mpi.env; set +a
echo "== tests, serial =="
timeout 1800 "$PY" -m pytest -q "$@"
echo "== tests, mpirun -n 2 =="
timeout 1800 mpirun -n 2 "$PY" -m pytest -q --color=no -m "not serial" "$@"
