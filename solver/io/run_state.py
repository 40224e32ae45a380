"""How a run folder's run ended, read from its ``summary.json`` (``python -m solver status``).

A run writes ``summary.json`` when it starts (``status`` ``running``, the ``pid`` and ``host``
of rank 0), replaces it at most once a second while it runs and once more with the final
status; ``steps.csv`` has a row for every complete step and gives the last one. A folder whose
summary still says ``running`` while its process is gone (``SIGKILL``, the out-of-memory
killer, a node failure) was *killed*: its ``steps.csv`` and ``checkpoint/`` hold what it
completed. If its ``signals`` holds a signal, the run was asked to stop and killed before it
could (``mpirun`` kills the ranks soon after it forwards SIGTERM): *interrupted*.
"""

from __future__ import annotations

import json
import os
import signal
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["RunState", "read_state"]


@dataclass(frozen=True)
class RunState:
    """What a folder says of its run.

    Attributes:
        word: ``finished``, ``running``, ``killed`` or the run's final status
            (``interrupted``, ``diverged:...``, ``error``, ...).
        line: one line for a person.
        finished: whether the run ended as it should (``status`` ``ok``).
    """

    word: str
    line: str
    finished: bool


def _alive(pid: Any, host: Any) -> bool | None:
    """Whether the process ``pid`` on ``host`` exists (``None``: another host, unknown)."""
    if host != socket.gethostname():
        return None
    if not isinstance(pid, int) or isinstance(pid, bool) or not 0 < pid <= 2**22:
        return False  # no process of a run (0 and negatives would name process groups)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return not _zombie(pid)


def _zombie(pid: int) -> bool:
    """Whether ``pid`` has ended and waits for its parent to collect it (state ``Z``)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rfind(")") + 1:].split()[:1] == ["Z"]


def _checkpoint(out: Path) -> str:
    """`` (its last checkpoint: step N, --restart OUT continues it)``, or nothing."""
    try:
        meta = json.loads((out / "checkpoint" / "meta.json").read_text())
        step = int(meta["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return ""
    return f"; its last checkpoint is step {step}: --restart {out} continues it"


def _last_row(out: Path, steps: int, t: float) -> tuple[int, float]:
    """The step and time of the last row of ``steps.csv`` (else the summary's)."""
    try:
        with open(out / "steps.csv", "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 65536))
            rows = f.read().decode(errors="replace").strip().splitlines()
        step, time_ = rows[-1].split(",")[:2]
        return int(step), float(time_)
    except (OSError, ValueError, IndexError):
        return steps, t


def _first_signal(out: Path) -> str | None:
    """The name of the first signal in ``out/signals``, or ``None``."""
    try:
        first = (out / "signals").read_bytes()[:1]
        return signal.Signals(first[0]).name if first else None
    except (OSError, ValueError):
        return None


def _killed(out: Path, pid: Any, steps: int, t: float) -> RunState:
    """A run whose process is gone with its summary saying ``running``."""
    name, where = _first_signal(out), f"{out}: "
    if name is None:
        return RunState("killed", f"{where}killed after step {steps} (t = {t:g} s): its "
                        f"process {pid} is gone{_checkpoint(out)}", False)
    return RunState("interrupted", f"{where}interrupted by {name} after step {steps} "
                    f"(t = {t:g} s), and killed before it ended the step{_checkpoint(out)}",
                    False)


def read_state(out: str | Path) -> RunState:
    """The state of the run in ``out``.

    Raises:
        ValueError: for a folder without a readable ``summary.json``.
    """
    out = Path(out)
    try:
        summary = json.loads((out / "summary.json").read_text())
        status, steps, t = str(summary["status"]), int(summary["steps"]), float(summary["t"])
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(f"no readable summary.json in {str(out)!r}: give the output folder of "
                         "a run") from None
    where = f"{out}: "
    if status == "running":
        steps, t = _last_row(out, steps, t)
    if status == "ok":
        return RunState("finished", f"{where}finished, {steps} steps to t = {t:g} s", True)
    if status != "running":
        by = f" by {summary['interrupted_by']}" if summary.get("interrupted_by") else ""
        return RunState(status, f"{where}{status}{by} after step {steps} (t = {t:g} s)"
                        f"{_checkpoint(out)}", False)
    alive = _alive(summary.get("pid"), summary.get("host"))
    if alive is False:
        return _killed(out, summary.get("pid"), steps, t)
    on = "" if alive else f" on {summary.get('host')}"
    return RunState("running", f"{where}running (pid {summary.get('pid')}{on}), at step "
                    f"{steps} (t = {t:g} s)", False)
