"""Shared by the pvpython scripts: open a solver XDMF file as one grid holding ``displacement``.

dolfinx writes each function as its own temporal grid collection; ParaView's ``Xdmf3ReaderT``
shows them as blocks (here ``velocity`` then ``displacement``, each on the mesh's points).
"""

from paraview import servermanager
from paraview.simple import ExtractBlock, MergeBlocks, Xdmf3ReaderT


def open_displacement(path, array="displacement"):
    """Return ``(reader, grid)``: the reader and a pipeline source with only ``array``'s block."""
    reader = Xdmf3ReaderT(FileName=[path])
    reader.UpdatePipelineInformation()
    times = list(reader.TimestepValues) if reader.TimestepValues else [0.0]
    reader.UpdatePipeline(times[0])
    data = servermanager.Fetch(reader)
    for i in range(data.GetNumberOfBlocks()):
        block = data.GetBlock(i)
        if block is not None and block.GetPointData().GetArray(array) is not None:
            picked = ExtractBlock(Input=reader, Selectors=[f"/Root/Block{i}"])
            return reader, MergeBlocks(Input=picked)
    raise SystemExit(f"{path}: no block with the point array {array!r}")
