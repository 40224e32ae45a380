"""Meshes: gmsh as the source of every mesh a scene names, distributed by dolfinx."""
