#!/usr/bin/env bash
# The test suite, serially and then under `mpirun -n 2`.
# Usage: scripts/run-tests.sh [PYTHON] [quick|full|all] [pytest arguments...]
#   quick (make test): everything but the tests marked `full`, in about ten minutes;
#   full (make test-full): only those, the long verification and the studies' runs;
#   all (the default, and the Debian 13 leg): both.
# pytest's exit code is kept: any failure, or no test collected (exit 5), fails the script.
# Each pass has a time limit ($SOLVER_SERIAL_LIMIT_S, $SOLVER_MPI_LIMIT_S override it); a pass
# that runs past it ends with a line saying so (pytest has printed the tracebacks of a test
# stuck for faulthandler_timeout seconds before that).
# The serial pass spreads its tests over one pytest-xdist worker a core
# ($SOLVER_TEST_WORKERS overrides the count; 0 runs them in pytest's own process).
# Under mpirun every rank runs pytest; rank 0 reports, the other ranks' report is shown only
# when they fail.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
shift || true
TIER=all
case "${1:-}" in quick|full|all) TIER=$1; shift ;; esac
case "$TIER" in
  quick) MARK="not full"; SERIAL_S=1200; MPI_S=900 ;;
  full) MARK="full"; SERIAL_S=1800; MPI_S=1800 ;;
  all) MARK=""; SERIAL_S=2400; MPI_S=1800 ;;
esac
SERIAL_S=${SOLVER_SERIAL_LIMIT_S:-$SERIAL_S}
MPI_S=${SOLVER_MPI_LIMIT_S:-$MPI_S}
MPI_MARK="not serial${MARK:+ and ($MARK)}"
set -a; . ./mpi.env; set +a

limit() {  # limit SECONDS NAME COMMAND...: run it, and name the pass that ran out of time
  local seconds=$1 name=$2 rc=0
  shift 2
  timeout --kill-after=30 "$seconds" "$@" || rc=$?
  if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
    echo "error: the $name pass ran past its limit of $seconds s and was stopped" >&2
  fi
  return "$rc"
}

echo "== tests ($TIER), serial =="
limit "$SERIAL_S" serial "$PY" -m pytest -q -n "${SOLVER_TEST_WORKERS:-auto}" ${MARK:+-m "$MARK"} "$@"
echo "== tests ($TIER), mpirun -n 2 =="
limit "$MPI_S" "mpirun -n 2" mpirun -n 2 bash -c '
  rank=${OMPI_COMM_WORLD_RANK:-${PMIX_RANK:-0}}
  if [ "$rank" = 0 ]; then exec "$0" -m pytest -q --color=no -m "$1" "${@:2}"; fi
  log=$(mktemp)
  rc=0
  "$0" -m pytest -q --color=no -m "$1" "${@:2}" > "$log" 2>&1 || rc=$?
  if [ "$rc" -ne 0 ]; then echo "== rank $rank: pytest exit $rc =="; cat "$log"; fi
  rm -f "$log"
  exit "$rc"' "$PY" "$MPI_MARK" "$@"
