"""Render a solver XDMF result to a PNG with ParaView (run with ``pvpython``).

Usage: ``xvfb-run -a pvpython scripts/pv_render.py RESULT.xdmf PICTURE.png [TIME]``. Shows the
mesh deformed by ``displacement`` (``Warp By Vector``, scale 1) at TIME (default: the last
time), coloured by the displacement magnitude, over the undeformed outline.
"""

import sys

from paraview.simple import (
    ColorBy,
    GetActiveViewOrCreate,
    GetScalarBar,
    Hide3DWidgets,
    Outline,
    ResetCamera,
    SaveScreenshot,
    Show,
    WarpByVector,
)
from pv_common import open_displacement

path, png = sys.argv[1], sys.argv[2]
reader, grid = open_displacement(path)
times = list(reader.TimestepValues)
t = float(sys.argv[3]) if len(sys.argv) > 3 else times[-1]
view = GetActiveViewOrCreate("RenderView")
view.ViewSize = [1200, 600]
view.ViewTime = t
if hasattr(view, "UseColorPaletteForBackground"):
    view.UseColorPaletteForBackground = 0
view.Background = [1.0, 1.0, 1.0]
view.OrientationAxesVisibility = 1
outline = Show(Outline(Input=grid), view)
outline.DiffuseColor = [0.4, 0.4, 0.4]
warp = WarpByVector(Input=grid, Vectors=["POINTS", "displacement"], ScaleFactor=1.0)
shown = Show(warp, view)
shown.SetRepresentationType("Surface With Edges")
ColorBy(shown, ("POINTS", "displacement", "Magnitude"))
shown.RescaleTransferFunctionToDataRange(True, False)
shown.SetScalarBarVisibility(view, True)
bar = GetScalarBar(shown.LookupTable, view)
bar.Title = "|u| (m)"
bar.ComponentTitle = ""
bar.TitleColor = bar.LabelColor = [0.1, 0.1, 0.1]
Hide3DWidgets(proxy=warp)
view.CameraPosition = [0.5, -2.2, 0.3]
view.CameraFocalPoint = [0.5, 0.05, -0.4]
view.CameraViewUp = [0.0, 0.0, 1.0]
ResetCamera(view)
SaveScreenshot(png, view, ImageResolution=[1200, 600])
print(f"t = {t:g} s written to {png}")
