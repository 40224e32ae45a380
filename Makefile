# Every command gets the MPI-as-root environment from mpi.env (the one place it is set).
include mpi.env
export $(shell sed -n 's/^\([A-Z_]*\)=.*/\1/p' mpi.env)

VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.solver-installed
NP ?= 2

.PHONY: setup demo test test-full docs lint keys architecture output-cost contact surface stress compare solvers bench scaling studies time-convergence \
	space-convergence verification speed-vs-error adaptive pictures test-debian13 clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh scripts/debian-packages.txt scripts/docs-packages.txt \
		scripts/python-packages.txt scripts/python-packages-py313.txt
	scripts/setup.sh $(VENV)

## make demo: the neo-Hookean cantilever under mpirun -n 2, output in out/cantilever/
demo: $(STAMP)
	mpirun -n $(NP) $(PY) demos/cantilever.py --out out/cantilever

## make test: lint, then the test suite serially (one pytest-xdist worker a core) and under
## mpirun -n 2 (the long verification and the studies' runs are make test-full)
test: $(STAMP) lint
	scripts/run-tests.sh $(PY) quick

## make test-full: the tests make test leaves out (marked full), serially and under mpirun -n 2
test-full: $(STAMP)
	scripts/run-tests.sh $(PY) full

## make docs: the documentation site in docs/_build/html (warnings are errors; every internal
## link checked by MyST)
docs: $(STAMP)
	$(PY) -m sphinx -W --keep-going -b html -q docs docs/_build/html

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

## make keys: the tables of scene keys and materials in docs/, from the code
keys: $(STAMP)
	$(PY) scripts/scene_keys.py

## make architecture: the package's parts and their imports (docs/architecture.md, package.png)
architecture: $(STAMP)
	$(PY) scripts/package_map.py

## make contact: contact verification and hard cases (studies/contact.py), friction refreshes
## (studies/friction.py): docs/contact.md
contact: $(STAMP)
	mpirun -n $(NP) $(PY) studies/contact.py --out out/contact
	$(PY) studies/friction.py --out out/friction

## make surface: the cost of the mesh's contact with itself at 1e3 to 1e5 surface vertices
## (studies/surface_contact.py): docs/contact.md
surface: $(STAMP)
	$(PY) studies/surface_contact.py --out out/surface

## make stress: the stress suite table (studies/stress.py) in out/stress/stress.csv
stress: $(STAMP)
	mpirun -n $(NP) $(PY) studies/stress.py --out out/stress

## make compare: mass-spring against FEM on the cantilever (table, CSV, PNG in out/compare/)
compare: $(STAMP)
	mpirun -n $(NP) $(PY) studies/mass_spring_vs_fem.py --out out/compare
	cp out/compare/mass_spring_vs_fem.png docs/

## make solvers: every solver preset on the same steps (docs/solvers.md table, CSV, PNG in out/solvers/)
solvers: $(STAMP)
	mpirun -n $(NP) $(PY) studies/solvers.py --out out/solvers
	cp out/solvers/solvers.png docs/

## make bench: where the time of a step goes (studies/benchmark.py, out/bench/benchmark.json),
## then every preset with and without reuse side by side (studies/reuse.py: docs/performance.md)
bench: $(STAMP)
	mpirun -n $(NP) $(PY) studies/benchmark.py --out out/bench
	$(PY) studies/reuse.py --out out/bench

## make output-cost: output time per step for runs of 100, 1000 and 10000 steps (out/output/)
output-cost: $(STAMP)
	$(PY) studies/output_cost.py --out out/output

## make scaling: time per step against dofs, P1 and P2, LU and AMG, reuse off and on (docs/performance.md)
scaling: $(STAMP)
	$(PY) studies/scaling.py --out out/scaling
	cp out/scaling/scaling.png docs/

## make studies: the four convergence and accuracy studies (tables, CSV, PNG in out/)
studies: time-convergence space-convergence verification speed-vs-error

time-convergence: $(STAMP)
	mpirun -n $(NP) $(PY) studies/time_convergence.py --out out/time
	cp out/time/time_convergence.png docs/

space-convergence: $(STAMP)
	mpirun -n $(NP) $(PY) studies/space_convergence.py --out out/space
	cp out/space/space_convergence.png docs/

verification: $(STAMP)
	mpirun -n $(NP) $(PY) studies/verification.py --out out/verification
	cp out/verification/verification.png docs/

speed-vs-error: $(STAMP)
	mpirun -n $(NP) $(PY) studies/speed_vs_error.py --out out/speed
	cp out/speed/speed_vs_error.png docs/

## make adaptive: error against wall time, fixed steps and tolerances (docs/studies.md)
adaptive: $(STAMP)
	mpirun -n $(NP) $(PY) studies/adaptive.py --out out/adaptive
	cp out/adaptive/adaptive.png docs/

## make pictures: ParaView (pvpython under xvfb-run) renders the demo result to docs/cantilever.png
pictures: demo
	command -v pvpython >/dev/null && command -v xvfb-run >/dev/null || scripts/setup-paraview.sh
	$(PY) -m solver render out/cantilever --field displacement --size 1200 600 \
		--png docs/cantilever.png

## make test-debian13: the same suite on Debian 13's dolfinx 0.9 (debootstrap root, cached)
test-debian13: $(STAMP)
	HOST_PYTHON=$(PY) scripts/debian13.sh

clean:
	rm -rf out docs/_build docs/demos
