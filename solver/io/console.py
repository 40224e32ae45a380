"""What a run prints: the progress bar of long runs and the closing summary."""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["ProgressBar", "format_summary", "say"]


def say(line: str) -> None:
    """Print ``line`` to stdout; once the reader has gone (``--log | head``), print nothing.

    A closed pipe is no failure of the run: stdout is pointed at ``/dev/null`` and the run goes
    on to write its files (SIGPIPE is ignored, :func:`solver.interrupt.handling`).
    """
    import os

    try:
        print(line, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def format_summary(summary: dict[str, Any]) -> str:
    """Return the short human-readable block printed at the end of a run."""
    newton = summary["newton_its"]
    per_step = " ".join(str(n) for n in newton["per_step"])
    wall = summary["wall_s"]
    lines = [
        f"status      {summary['status']}",
        f"mesh        {summary['cells']} cells, {summary['dofs']} dofs, "
        f"{summary['versions']['mpi_ranks']} rank(s)",
        f"steps       {summary['steps']} of dt <= {summary['dt']:g} s (t = {summary['t']:g} of "
        f"{summary['t_end']:g} s, {summary['cutbacks']} cutbacks"
        + (f", {summary['rejected_steps']} above the tolerance"
           if summary.get("rejected_steps") else "")
        + (f", smallest {summary['smallest_dt']:.3g} s"
           if summary.get("smallest_dt") and summary["smallest_dt"] < summary["dt"] else "")
        + ")",
        f"newton      {newton['total']} its, mean {newton['mean']:.2f}, max {newton['max']}"
        f"; per step: {per_step}",
        f"linear      {summary['ksp_its']['total']} its "
        f"({summary['ksp_its']['total'] / max(newton['total'], 1):.1f} per Newton it)"
        + (f", preset {solver.get('resolved_preset') or solver.get('preset')}"
           if (solver := summary.get("solver")) else ""),
        "wall time   "
        + ", ".join(f"{k} {wall[k]:.2f}s" for k in ("mesh", "compile", "assemble", "solve",
                                                     "output", "total")),
    ]
    for name, value in summary.get("probes", {}).items():
        lines.append(f"probe {name:<5} u = [{value[0]:.6g}, {value[1]:.6g}, {value[2]:.6g}] m")
    return "\n".join(lines)


class ProgressBar:
    r"""A one-line progress display on rank 0, drawn by tqdm.

    ``[#####.....]  45.0%  t = 0.225 / 0.5 s  step 27  newton 2  cutbacks 0  eta 00:03``,
    redrawn in place at most every ``interval`` seconds and closed with a newline; it draws
    nothing unless ``enabled``. The CLI enables it only when stdout is a terminal and neither
    ``--quiet`` nor ``--log`` is given (``--progress on|off`` decides otherwise).
    """

    FORMAT = ("[{bar:30}] {percentage:5.1f}%  t = {n:.4g} / {total:.4g} s  {postfix}  "
              "eta {remaining}")

    def __init__(self, t_end: float, enabled: bool, stream: Any = None, interval: float = 0.2):
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=t_end, file=stream if stream is not None else sys.stdout,
                             bar_format=self.FORMAT, ascii=".#", mininterval=interval,
                             dynamic_ncols=False, leave=True)

    def update(self, step: int, t: float, newton_its: int, cutbacks: int = 0) -> None:
        """Redraw for the state after ``step`` (time ``t``)."""
        if self._bar is None:
            return
        self._bar.set_postfix_str(f"step {step}  newton {newton_its}  cutbacks {cutbacks}",
                                  refresh=False)
        self._bar.update(t - self._bar.n)

    def close(self) -> None:
        """End the line."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
