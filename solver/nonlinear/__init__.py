"""The step's nonlinear solve: PETSc SNES, the energy line search, presets, reuse, auto."""
