"""The physics of a step: materials, kinematics, energy terms, integrators, damping."""
