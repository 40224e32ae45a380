"""The demos are tested as users run them: serially and under ``mpirun -n 2``."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, mpi_env


def run_demo(script: str, out, np_: int, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, str(ROOT / "demos" / script), "--out", str(out), *args]
    if np_ > 1:
        cmd = ["mpirun", "-n", str(np_), *cmd]
    env = {**os.environ, **mpi_env(), "PYTHONPATH": str(ROOT)}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT,
                          check=False)


@pytest.mark.serial
def test_cantilever_demo_serial_and_two_ranks(tmp_path):
    tips = []
    for np_ in (1, 2):
        out = tmp_path / f"np{np_}"
        proc = run_demo("cantilever.py", out, np_, "--steps", "6")
        assert proc.returncode == 0, proc.stderr
        assert "status      ok" in proc.stdout and "newton" in proc.stdout, proc.stdout
        summary = json.loads((out / "summary.json").read_text())
        assert summary["steps"] == 6 and summary["versions"]["mpi_ranks"] == np_
        assert (out / "displacement.xdmf").is_file() and (out / "displacement.h5").is_file()
        tips.append(np.array(summary["probes"]["tip"]))
    assert tips[0][2] < -0.05, "the tip falls under gravity"
    assert np.linalg.norm(tips[1] - tips[0]) < 1e-8 * np.linalg.norm(tips[0])
