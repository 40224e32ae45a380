#!/usr/bin/env bash
# The test suite, serially and then under `mpirun -n 2`, with the interpreter given as $1.
# pytest's exit code is kept: any failure, or no test collected (exit 5), fails the script.
# Under mpirun every rank runs pytest; rank 0 reports, the other ranks' report is shown only
# when they fail.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
shift || true
set -a; . ./mpi.env; set +a
echo "== tests, serial =="
timeout 1800 "$PY" -m pytest -q "$@"
echo "== tests, mpirun -n 2 =="
timeout 1800 mpirun -n 2 bash -c '
  rank=${OMPI_COMM_WORLD_RANK:-${PMIX_RANK:-0}}
  if [ "$rank" = 0 ]; then exec "$0" -m pytest -q --color=no -m "not serial" "$@"; fi
  log=$(mktemp)
  rc=0
  "$0" -m pytest -q --color=no -m "not serial" "$@" > "$log" 2>&1 || rc=$?
  if [ "$rc" -ne 0 ]; then echo "== rank $rank: pytest exit $rc =="; cat "$log"; fi
  rm -f "$log"
  exit "$rc"' "$PY" "$@"
