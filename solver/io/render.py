"""``python -m solver render OUT``: PNG pictures of a run, drawn by ParaView.

The arguments are checked here against the run's ``displacement.xdmf`` (its stored times and
fields, read as XML); the drawing is ``solver/io/pvpython/pv_render.py`` under ``pvpython`` (through
``xvfb-run`` when there is no display): the deformed body coloured by a field, the obstacles of
``obstacles.pvd``, the camera fitted to the body's bounds.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

__all__ = ["X_CONNECT_TRIES", "RenderError", "RenderRequest", "command", "pvpython", "render",
           "stored_fields"]

SCRIPT = Path(__file__).resolve().parent / "pvpython" / "pv_render.py"
"""The pvpython script that draws (package data: installed with the package)."""

_COMPONENTS = {"x": 0, "y": 1, "z": 2, "magnitude": -1}


class RenderError(ValueError):
    """A request that cannot be drawn (no such folder, time or field); one line."""


@dataclass(frozen=True)
class RenderRequest:
    """What to draw: the run folder, the times, the field and component, the picture.

    ``times``: ``None`` draws the last stored time, ``"all"`` every one, a list the stored
    times nearest its values.
    """

    out: Path
    times: list[float] | str | None = None
    field: str | None = None
    component: str = "magnitude"
    png: Path | None = None
    size: tuple[int, int] = (1200, 800)
    camera: str = "iso"
    """``x``, ``y``, ``z`` (along that axis) or ``iso``."""
    zoom: float = 1.0


def stored_fields(xdmf: Path) -> tuple[list[float], dict[str, tuple[str, str]]]:
    """The times of ``xdmf`` and its fields ``name -> (AttributeType, Center)``."""
    try:
        root = ET.parse(xdmf).getroot()
    except (OSError, ET.ParseError) as err:
        raise RenderError(f"{xdmf}: not a readable XDMF file ({err})") from None
    grids = [g for g in root.iter("Grid") if g.find("Time") is not None]
    if not grids:
        raise RenderError(f"{xdmf}: no time step written yet")
    try:
        times = [float(g.find("Time").get("Value", "nan")) for g in grids]  # type: ignore[union-attr]
    except ValueError:
        times = [math.nan]
    if not all(math.isfinite(t) for t in times):
        raise RenderError(f"{xdmf}: a time value is not a number; not a run's file")
    fields = {a.get("Name", ""): (a.get("AttributeType", ""), a.get("Center", ""))
              for a in grids[0].iter("Attribute")}
    return times, fields


def _times(request: RenderRequest, stored: list[float]) -> list[float]:
    if request.times is None:
        return [stored[-1]]
    if request.times == "all":
        return stored
    assert isinstance(request.times, list)
    tol = 1e-9 * max(abs(stored[-1]), abs(stored[0]), 1e-300)
    for t in request.times:
        if not stored[0] - tol <= t <= stored[-1] + tol:
            raise RenderError(f"--time {t:g} is outside the stored times "
                              f"[{stored[0]:g}, {stored[-1]:g}] s")
    return [min(stored, key=lambda s: abs(s - t)) for t in request.times]  # the nearest


def command(request: RenderRequest) -> list[str]:
    """The pvpython command line that draws ``request`` (checked against the files)."""
    xdmf = request.out / "displacement.xdmf"
    if not xdmf.is_file():
        raise RenderError(f"no displacement.xdmf in {str(request.out)!r}: give the output "
                          "folder of a run that wrote fields ([output] xdmf = true)")
    stored, fields = stored_fields(xdmf)
    if "displacement" not in fields:
        raise RenderError(f"{xdmf} has no displacement field to deform the mesh by: run with "
                          '"displacement" in [output] fields')
    field = request.field or ("velocity" if "velocity" in fields else "displacement")
    if field not in fields:
        raise RenderError(f"--field {field!r} is not in {xdmf.name}; it has "
                          f"{', '.join(fields)}")
    kind = fields[field][0]
    if request.component not in _COMPONENTS:
        raise RenderError(f"--component must be one of {', '.join(_COMPONENTS)}, got "
                          f"{request.component!r}")
    component = _COMPONENTS[request.component]
    if kind == "Scalar":
        component = 0
    elif kind != "Vector" and component >= 0:
        raise RenderError(f"--component {request.component} is for vector fields; "
                          f"{field} is a {kind.lower()}: use magnitude")
    png = request.png or request.out / "render.png"
    title = field if kind != "Vector" else f"{field} ({request.component})"
    cmd = [str(SCRIPT.name), str(xdmf.resolve()), "--png", str(Path(png).resolve()),
           "--field", field, "--component", str(component), "--title", title,
           "--size", *map(str, request.size), "--camera", request.camera,
           "--zoom", repr(request.zoom)]
    for t in _times(request, stored):
        cmd += ["--time", repr(t)]
    obstacles = request.out / "obstacles.pvd"
    if obstacles.is_file():
        cmd += ["--obstacles", str(obstacles.resolve())]
    return cmd


def render(request: RenderRequest, timeout: float = 900) -> str:
    """Draw ``request``; returns what the drawing printed (a line per picture).

    Raises:
        RenderError: for a request that does not fit the run, or without ParaView.
        RuntimeError: if ParaView failed (its last error lines).
    """
    command(request)  # the request checked against the run before anything is written
    png = request.png or request.out / "render.png"
    if not png.parent.is_dir():
        raise RenderError(f"--png {str(png)!r}: no such folder")
    with tempfile.TemporaryDirectory(dir=png.parent, prefix=".render-") as tmp:
        # drawn in a folder of its own, then renamed into place: never through a planted link
        out = _draw(command(dataclasses.replace(request, png=Path(tmp) / png.name)), timeout)
        for picture in sorted(Path(tmp).glob(f"{png.stem}*.png")):
            os.replace(picture, png.parent / picture.name)
    return out.replace(str(Path(tmp).resolve()), str(png.parent.resolve()))


def _draw(cmd: list[str], timeout: float) -> str:
    """Run the pvpython command ``cmd``; what it printed."""
    proc = pvpython(cmd, SCRIPT.parent, timeout)
    if proc.returncode != 0:
        tail = " ".join(proc.stderr.strip().splitlines()[-3:])
        raise RuntimeError(f"ParaView failed (exit {proc.returncode}): {tail}")
    return proc.stdout


X_CONNECT_TRIES = 4
"""How many times pvpython is started when it cannot connect to its X server."""

_NO_X_CONNECTION = "bad X server connection"
"""What VTK prints before it aborts when ``XOpenDisplay`` fails."""


def pvpython(args: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """Run ``pvpython ARGS`` in ``cwd`` (under ``xvfb-run -a`` without a display).

    Debian 12's Xvfb drops some new connections that follow a client's disconnection
    closely, and VTK opens and closes a display before its render window opens one; it then
    aborts with "bad X server connection". A run that ended so is started again, up to
    ``X_CONNECT_TRIES`` times; any other failure is returned at once.

    Raises:
        RenderError: without ``pvpython``.
    """
    exe = shutil.which("pvpython")
    if exe is None:
        raise RenderError("render needs ParaView's pvpython: apt-get install paraview "
                          "python3-paraview xvfb (scripts/setup-paraview.sh)")
    cmd = [exe, *args]
    if not os.environ.get("DISPLAY"):
        xvfb = shutil.which("xvfb-run")
        cmd = [xvfb, "-a", *cmd] if xvfb else [exe, "--force-offscreen-rendering", *args]
    for _ in range(X_CONNECT_TRIES):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=cwd,
                              check=False)
        if proc.returncode == 0 or _NO_X_CONNECTION not in proc.stderr:
            break
    return proc
