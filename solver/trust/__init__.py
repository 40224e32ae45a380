"""Input from strangers: the ``.geo`` allow-list, the option allow-list, confinement."""
