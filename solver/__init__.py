"""Implicit-Euler hyperelastic elastodynamics on FEniCSx.

Every time step minimises the incremental potential
``g(u) = 1/(2 h^2) ||u - y||_M^2 + Pi(u)`` with PETSc SNES (Newton, backtracking line search
on g). The public surface is small:

* :func:`solver.scene.load_scene` reads a scene TOML file into a :class:`solver.scene.Scene`;
* :func:`solver.simulation.run` runs it and writes ``summary.json``, ``steps.csv`` and XDMF;
* :mod:`solver.materials` holds the strain-energy densities ``psi(F)``.
"""

__version__ = "0.1.0"
