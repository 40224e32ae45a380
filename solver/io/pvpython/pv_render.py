"""Render a solver run to PNG pictures with ParaView: the pvpython side of ``solver render``.

Usage (normally through ``python -m solver render OUT``, which checks the arguments first):
``xvfb-run -a pvpython scripts/pv_render.py RESULT.xdmf --png PICTURE.png [--time T ...]
[--field NAME] [--component K] [--title TEXT] [--obstacles OBSTACLES.pvd]
[--camera x|y|z|iso] [--zoom F]``. Shows the mesh deformed by
``displacement`` (``Warp By Vector``, scale 1) over its undeformed outline, coloured by the
field (point or cell data; ``--component -1``: the magnitude; one colour scale over all stored
times), with the obstacles as grey
translucent surfaces; the camera is fitted to the deformed body's bounds over all the times
drawn and kept for each picture, looking along ``--camera`` (from +x, -y, +z, or from above at
an angle) from ``1/zoom`` times the fitted distance. Several times give ``PICTURE_0000.png``,
... in order.
"""

import argparse
import math

from paraview import servermanager
from paraview.simple import (
    ColorBy,
    GetActiveViewOrCreate,
    GetScalarBar,
    Hide3DWidgets,
    Outline,
    PVDReader,
    SaveScreenshot,
    Show,
    UpdatePipeline,
    WarpByVector,
)
from pv_common import open_displacement

parser = argparse.ArgumentParser(description="Render a solver XDMF result to PNG with ParaView.")
parser.add_argument("xdmf", help="the run's displacement.xdmf")
parser.add_argument("--png", required=True, help="the picture (numbered for several times)")
parser.add_argument("--time", type=float, action="append", help="a stored time (repeatable)")
parser.add_argument("--field", default="displacement", help="the array to colour by")
parser.add_argument("--component", type=int, default=-1, help="its component (-1: magnitude)")
parser.add_argument("--obstacles", default=None, help="obstacles.pvd of the run")
parser.add_argument("--size", type=int, nargs=2, default=[1200, 800], help="pixels")
parser.add_argument("--title", default=None, help="of the colour bar (default the field)")
parser.add_argument("--camera", default="iso", choices=["x", "y", "z", "iso"],
                    help="along an axis, or from above at an angle")
parser.add_argument("--zoom", type=float, default=1.0, help="closer (> 1) than fitted")
args = parser.parse_args()

reader, grid = open_displacement(args.xdmf)
times = args.time or [list(reader.TimestepValues)[-1]]
warp = WarpByVector(Input=grid, Vectors=["POINTS", "displacement"], ScaleFactor=1.0)
bounds = None
for t in times:  # the deformed body's bounds over every time drawn
    UpdatePipeline(time=t, proxy=warp)
    b = servermanager.Fetch(warp).GetBounds()
    bounds = b if bounds is None else [min(bounds[i], b[i]) if i % 2 == 0 else
                                       max(bounds[i], b[i]) for i in range(6)]

view = GetActiveViewOrCreate("RenderView")
view.ViewSize = list(args.size)
if hasattr(view, "UseColorPaletteForBackground"):
    view.UseColorPaletteForBackground = 0
view.Background = [1.0, 1.0, 1.0]
view.OrientationAxesVisibility = 1
outline = Show(Outline(Input=grid), view)
outline.DiffuseColor = [0.4, 0.4, 0.4]
shown = Show(warp, view)
shown.SetRepresentationType("Surface With Edges")
data = servermanager.Fetch(grid)
where = "CELLS" if data.GetCellData().GetArray(args.field) is not None else "POINTS"
if args.component < 0:
    ColorBy(shown, (where, args.field, "Magnitude"))
else:
    ColorBy(shown, (where, args.field, str(args.component)))
shown.SetScalarBarVisibility(view, True)
bar = GetScalarBar(shown.LookupTable, view)
bar.Title = args.title or args.field
bar.ComponentTitle = ""
bar.TitleColor = bar.LabelColor = [0.1, 0.1, 0.1]
Hide3DWidgets(proxy=warp)
if args.obstacles:
    obstacles = Show(PVDReader(FileName=args.obstacles), view)
    obstacles.DiffuseColor = [0.55, 0.55, 0.6]
    obstacles.Opacity = 0.35

centre = [(bounds[2 * i] + bounds[2 * i + 1]) / 2 for i in range(3)]
radius = max(0.5 * math.dist(bounds[0::2], bounds[1::2]), 1e-12)
direction, up = {"x": ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0]), "y": ([0.0, -1.0, 0.0], [0.0, 0.0, 1.0]),
                 "z": ([0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
                 "iso": ([1.0, -1.6, 0.9], [0.0, 0.0, 1.0])}[args.camera]
norm = math.hypot(*direction)
distance = 1.15 * radius / math.sin(math.radians(view.CameraViewAngle / 2)) / args.zoom
view.CameraFocalPoint = centre
view.CameraPosition = [c + distance * d / norm for c, d in zip(centre, direction, strict=True)]
view.CameraViewUp = up

view.ViewTime = times[-1]
shown.RescaleTransferFunctionToDataRangeOverTime()  # one colour scale for every picture
stem = args.png[:-4] if args.png.lower().endswith(".png") else args.png
for k, t in enumerate(times):
    view.ViewTime = t
    png = args.png if len(times) == 1 else f"{stem}_{k:04d}.png"
    SaveScreenshot(png, view, ImageResolution=list(args.size))
    print(f"t = {t:g} s written to {png}")
