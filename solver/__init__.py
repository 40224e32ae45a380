"""Implicit-Euler hyperelastic elastodynamics on FEniCSx.

Every time step minimises the incremental potential
``g(u) = 1/(2 h^2) ||u - y||_M^2 + Pi(u)`` with PETSc SNES (Newton, backtracking line search
on g). The public surface is small:

* :func:`solver.scene.load_scene` reads a scene TOML file into a :class:`solver.scene.Scene`,
  :func:`solver.scene.with_changes` changes one;
* :func:`solver.simulation.run` runs it and writes ``summary.json``, ``steps.csv`` and XDMF;
* :func:`solver.fem.build` and :class:`solver.timeloop.Stepper` build and step a model by
  hand (loads no scene can declare, studies);
* :mod:`solver.physics.materials` holds the strain-energy densities ``psi(F)``.
"""

__version__ = "0.1.0"
