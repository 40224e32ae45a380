"""Contact: rigid and meshed obstacles, the IPC barrier and friction, the surface contact."""
