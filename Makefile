# Every command gets the MPI-as-root environment from mpi.env (the one place it is set).
include mpi.env
export $(shell sed -n 's/^\([A-Z_]*\)=.*/\1/p' mpi.env)

VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.solver-installed
NP ?= 2

.PHONY: setup demo test lint stress compare solvers test-debian13 clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh scripts/debian-packages.txt
	scripts/setup.sh $(VENV)

## make demo: the neo-Hookean cantilever under mpirun -n 2, output in out/cantilever/
demo: $(STAMP)
	mpirun -n $(NP) $(PY) demos/cantilever.py --out out/cantilever

## make test: lint, then the test suite serially and under mpirun -n 2
test: $(STAMP) lint
	scripts/run-tests.sh $(PY)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

## make stress: the stress suite table (demos/stress_tests.py) in out/stress/stress.csv
stress: $(STAMP)
	mpirun -n $(NP) $(PY) demos/stress_tests.py --out out/stress

## make compare: mass-spring against FEM on the cantilever (table, CSV, PNG in out/compare/)
compare: $(STAMP)
	mpirun -n $(NP) $(PY) demos/mass_spring_vs_fem.py --out out/compare
	cp out/compare/mass_spring_vs_fem.png docs/

## make solvers: every solver preset on the same steps (table, CSV, PNG in out/solvers/)
solvers: $(STAMP)
	mpirun -n $(NP) $(PY) demos/study_solvers.py --out out/solvers
	cp out/solvers/solvers.png docs/

## make test-debian13: the same suite on Debian 13's dolfinx 0.9 (debootstrap root, cached)
test-debian13:
	scripts/debian13.sh

clean:
	rm -rf out
