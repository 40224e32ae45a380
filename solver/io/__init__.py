"""What a run reads and writes: the run folder, XDMF, checkpoints, plots and renders."""
