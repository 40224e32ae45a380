"""Shared by the pvpython scripts: open a solver XDMF file as one grid holding ``displacement``.

The solver's XDMF file holds one temporal collection whose grids carry ``displacement`` and
``velocity`` on the mesh's points; ParaView's ``Xdmf3ReaderT`` reads it as one unstructured
grid. (Files written by dolfinx itself hold one collection per function, which the reader
shows as blocks: then the block with the array is picked.)
"""

from paraview import servermanager
from paraview.simple import ExtractBlock, MergeBlocks, Xdmf3ReaderT


def open_displacement(path, array="displacement"):
    """Return ``(reader, grid)``: the reader and a pipeline source with ``array``."""
    reader = Xdmf3ReaderT(FileName=[path])
    reader.UpdatePipelineInformation()
    times = list(reader.TimestepValues) if reader.TimestepValues else [0.0]
    reader.UpdatePipeline(times[0])
    data = servermanager.Fetch(reader)
    if not hasattr(data, "GetNumberOfBlocks"):
        if data.GetPointData().GetArray(array) is None:
            raise SystemExit(f"{path}: no point array {array!r}")
        return reader, reader
    for i in range(data.GetNumberOfBlocks()):
        block = data.GetBlock(i)
        if block is not None and block.GetPointData().GetArray(array) is not None:
            picked = ExtractBlock(Input=reader, Selectors=[f"/Root/Block{i}"])
            return reader, MergeBlocks(Input=picked)
    raise SystemExit(f"{path}: no block with the point array {array!r}")
