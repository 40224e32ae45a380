"""Open a solver XDMF file in ParaView (run with ``pvpython``) and print what it sees as JSON.

Usage: ``xvfb-run -a pvpython scripts/pv_check.py out/cantilever/displacement.xdmf``. Prints
the reader's time values, the number of points and cells, and, at every time value, the range
of each displacement component and of its magnitude (as ParaView computes them), and the cell
arrays with their ranges: what ``tests/test_paraview.py`` compares with ``summary.json``,
``steps.csv`` and the file itself.
"""

import json
import sys

from paraview import servermanager
from paraview.simple import UpdatePipeline
from pv_common import open_displacement

path = sys.argv[1]
reader, merged = open_displacement(path)
times = [float(t) for t in reader.TimestepValues] if reader.TimestepValues else []
frames = []
for t in times:
    UpdatePipeline(time=t, proxy=merged)
    block = servermanager.Fetch(merged)
    arrays, cells = block.GetPointData(), block.GetCellData()
    u = arrays.GetArray("displacement")
    if u is None:
        names = [arrays.GetArrayName(i) for i in range(arrays.GetNumberOfArrays())]
        raise SystemExit(f"no point array displacement at t = {t}: {names}")
    frames.append({
        "t": t,
        "points": block.GetNumberOfPoints(),
        "cells": block.GetNumberOfCells(),
        "arrays": sorted(arrays.GetArrayName(i) for i in range(arrays.GetNumberOfArrays())),
        "displacement_range": [list(u.GetRange(c)) for c in range(3)],
        "magnitude_range": list(u.GetRange(-1)),
        "array_type": u.GetClassName(),
        "cell_arrays": {name: {"components": a.GetNumberOfComponents(),
                               "range": list(a.GetRange(0 if a.GetNumberOfComponents() == 1
                                                        else -1))}
                        for name, a in ((cells.GetArrayName(i), cells.GetArray(i))
                                        for i in range(cells.GetNumberOfArrays()))},
    })
print(json.dumps({"times": times, "frames": frames}))
