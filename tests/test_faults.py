"""Faults: signals end a run cleanly, a stale checkpoint is refused, one run per folder.

(A run killed with SIGKILL and restarted is in tests/test_checkpoint.py.)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest
from conftest import ROOT, beam_scene, mpi_env, run_cli, write_scene

from solver.io.output import parse_steps


def start(scene, out, *args, np_=1):
    cmd = [sys.executable, "-m", "solver", "run", str(scene), "--out", str(out), *args]
    if np_ > 1:
        cmd = ["mpirun", "-n", str(np_), *cmd]
    env = {**os.environ, **mpi_env(), "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT)


def wait_for_rows(out, n, proc, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        path = out / "steps.csv"
        if path.is_file() and len(path.read_text().splitlines()) > n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} rows after {timeout} s")


def wait_gone(pid, timeout=30):
    t0 = time.time()
    while os.path.exists(f"/proc/{pid}") and time.time() - t0 < timeout:
        time.sleep(0.05)


def long_scene(tmp_path):
    return write_scene(tmp_path / "long.toml", beam_scene(
        time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 5000}))


@pytest.mark.serial
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_ends_the_run_at_a_step_with_status_interrupted(tmp_path, sig, code):
    out = tmp_path / "o"
    proc = start(long_scene(tmp_path), out)
    wait_for_rows(out, 5, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"error: interrupted by {signal.Signals(sig).name}"), err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["interrupted_by"] == sig.name
    rows = parse_steps(out / "steps.csv")
    assert len(rows) == summary["steps"] + 1, "the last complete step, every row whole"
    assert rows[-1]["step"] == summary["steps"] < 5000


@pytest.mark.serial
def test_a_second_sigint_while_the_process_ends_keeps_the_exit_code(tmp_path):
    """Ctrl-C twice: the second one after the run returned, while the process ends.

    The script does what ``python -m solver`` does (``sys.exit(entry())``); the run is
    interrupted by a SIGINT from a timer, and after ``leaving`` the script sends itself
    another. It used to kill the process by the signal (exit -2).
    """
    script = (
        "import os, signal, sys, threading\n"
        "from solver.cli import leaving, main\n"
        "threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGINT)).start()\n"
        f"code = leaving(main(['run', {str(long_scene(tmp_path))!r}, '--out', "
        f"{str(tmp_path / 'o')!r}]))\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "sys.exit(code)\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 130, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.serial
def test_sigterm_to_mpirun_ends_both_ranks_with_status_interrupted(tmp_path):
    out = tmp_path / "o"
    proc = start(long_scene(tmp_path), out, np_=2)
    wait_for_rows(out, 5, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "Traceback" not in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted", summary["status"]
    rows = parse_steps(out / "steps.csv")
    assert len(rows) == summary["steps"] + 1


@pytest.mark.serial
def test_a_second_run_on_the_same_folder_is_refused_while_the_first_runs(tmp_path):
    scene = long_scene(tmp_path)
    out = tmp_path / "o"
    first = start(scene, out)
    wait_for_rows(out, 3, first)
    second = run_cli("run", str(scene), "--out", str(out), "--overwrite")
    assert second.returncode == 2, second.stderr
    assert f"is in use by pid {first.pid}" in second.stderr, second.stderr
    first.send_signal(signal.SIGTERM)
    first.communicate(timeout=60)
    rows = parse_steps(out / "steps.csv")
    assert [r["step"] for r in rows] == list(range(len(rows))), "one run's rows, in order"


@pytest.mark.serial
def test_a_checkpoint_of_an_earlier_run_is_refused(tmp_path):
    scene = write_scene(tmp_path / "s.toml", beam_scene(
        time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 12}))
    out = tmp_path / "o"
    assert run_cli("run", str(scene), "--out", str(out), "--checkpoint-every", "8").returncode == 0
    shutil.copytree(out / "checkpoint", tmp_path / "old-checkpoint")
    newer = run_cli("run", str(scene), "--out", str(out), "--overwrite", "--steps", "5")
    assert newer.returncode == 0, newer.stderr
    shutil.copytree(tmp_path / "old-checkpoint", out / "checkpoint")  # left behind somehow
    again = run_cli("run", str(scene), "--out", str(out), "--restart", str(out))
    assert again.returncode == 2 and "belongs to another run" in again.stderr, again.stderr
    assert len(parse_steps(out / "steps.csv")) == 6, "the newer run's rows are untouched"


@pytest.mark.serial
def test_a_full_disk_is_one_line_and_leaves_no_temporary_file(tmp_path):
    full = tmp_path / "full"
    full.mkdir()
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(full)],
                           capture_output=True, check=False)
    if mount.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        scene = write_scene(tmp_path / "s.toml", beam_scene(
            output={"xdmf": True}, time={"integrator": "implicit-euler", "dt": 1 / 60,
                                         "steps": 200}))
        proc = run_cli("run", str(scene), "--out", str(full / "o"))
        assert proc.returncode == 1, proc.stderr
        # (HDF5's C library prints its own diagnostic stack first when the XDMF write fails)
        errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
        assert len(errors) == 1 and errors[0].startswith("error: cannot write the outputs"), \
            proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr
        assert not list((full / "o").glob("*.tmp")), "no temporary file left"
    finally:
        subprocess.run(["umount", str(full)], check=False)


@pytest.mark.serial
def test_a_killed_first_compile_does_not_poison_the_cache(tmp_path):
    """A form build killed between its .c file and its .c.cached mark is redone.

    Every later run used to wait for the mark and fail; the unfinished build is now removed.
    """
    env = {**os.environ, **mpi_env(), "XDG_CACHE_HOME": str(tmp_path / "cache"),
           "PYTHONPATH": str(ROOT)}
    scene = write_scene(tmp_path / "s.toml", beam_scene())

    def run_once(out):
        return subprocess.run([sys.executable, "-m", "solver", "run", str(scene), "--out",
                               str(tmp_path / out), "--quiet"], env=env, cwd=ROOT,
                              capture_output=True, text=True, timeout=300, check=False)

    assert run_once("first").returncode == 0
    marks = sorted((tmp_path / "cache").rglob("*.c.cached"))
    assert marks, "the first run compiled its forms"
    for mark in marks[:1]:  # make one build look killed half-way: .c present, no mark, no .so
        mark.unlink()
        for so in mark.parent.glob(mark.name.split(".")[0] + "*.so"):
            so.unlink()
    again = run_once("second")
    assert again.returncode == 0, again.stderr
    assert "Traceback" not in again.stderr


def _p2_beam(tmp_path, resolution=0.02):
    """A P2 beam of some seconds per step (about 2.7 s on 2 ranks here at 0.02 m)."""
    data = beam_scene(time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 50})
    data["mesh"]["resolution"] = resolution
    data["discretization"] = {"degree": 2}
    data["solver"] = {"preset": "newton-lu"}  # every step factorises: no fast later steps
    return write_scene(tmp_path / "p2.toml", data)


@pytest.mark.serial
@pytest.mark.parametrize("ranks", [1, 2])
def test_a_signal_in_a_long_step_ends_it_at_the_next_newton_iteration(ranks, tmp_path):
    """SIGTERM early in a long step ends it at a Newton iteration (serially: steps = 1).

    The step is abandoned there and the run ends at the last complete step. Under ``mpirun``
    (2 ranks) the folder must say ``interrupted`` by SIGTERM either way: the ranks end the
    step themselves, or Open MPI kills them first (1 s after it forwards the signal in Open
    MPI 4, 0.25 s in Open MPI 5: a factorisation on a loaded machine takes longer) and the
    record of the signal says it (``status``).
    """
    out = tmp_path / "o"
    proc = start(_p2_beam(tmp_path, 0.02 if ranks == 1 else 0.03), out, np_=ranks)
    wait_for_rows(out, 2, proc)  # step 1 done: step 2 has begun
    pid = json.loads((out / "summary.json").read_text())["pid"]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    wait_gone(pid)  # mpirun 5 exits as it kills the ranks: they may take a moment to die
    told = run_cli("status", str(out))
    assert told.returncode == 1 and re.match(
        rf"{re.escape(str(out))}: interrupted by SIGTERM after step (\d+) ", told.stdout), \
        (told.stdout, err)
    steps = int(told.stdout.split(" after step ")[1].split()[0])
    assert len(parse_steps(out / "steps.csv")) == steps + 1, "the last complete step"
    if ranks == 1:  # mpirun may take a while to forward the signal: then step 2 ends first
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] == "interrupted" and summary["interrupted_by"] == "SIGTERM"
        assert summary["steps"] == 1 and proc.returncode == 143, (summary["steps"], err)


@pytest.mark.serial  # it starts a process and kills it
def test_a_signal_is_recorded_while_the_process_computes_in_c_and_then_killed(tmp_path):
    """The record of a signal is written at once: in a long LAPACK call, killed 0.3 s later.

    Python runs its handlers only between bytecodes; the byte in ``signals`` comes from its
    C-level handler. The process never returns to Python (it dies by SIGKILL), and the file
    still names the signal; ``status`` reads it for a run whose summary says ``running``.
    """
    record = tmp_path / "signals"
    script = ("from pathlib import Path\nimport numpy as np\nfrom solver import interrupt\n"
              "a = np.random.default_rng(0).random((1500, 1500))\n"
              f"with interrupt.handling(Path({str(record)!r})):\n"
              "    print('computing', flush=True)\n    np.linalg.eigvals(a)\n")
    env = {**os.environ, **mpi_env(), "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT)
    assert proc.stdout is not None and proc.stdout.readline() == "computing\n"
    time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.3)
    proc.kill()
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "still in LAPACK when it was killed"
    assert record.read_bytes() == bytes([signal.SIGTERM])


@pytest.mark.serial  # it runs the suite's own script
def test_a_test_pass_past_its_time_limit_ends_with_a_clear_failure(tmp_path):
    """scripts/run-tests.sh stops a pass that runs too long and says which; pytest dies."""
    (tmp_path / "test_hangs.py").write_text("import time\n\ndef test_hangs():\n"
                                            "    time.sleep(120)\n")
    t0 = time.monotonic()
    proc = subprocess.run(["scripts/run-tests.sh", sys.executable, "quick",
                           str(tmp_path / "test_hangs.py"), "-p", "no:cacheprovider"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "SOLVER_SERIAL_LIMIT_S": "5"})
    assert proc.returncode == 124, (proc.returncode, proc.stderr)
    assert "error: the serial pass ran past its limit of 5 s and was stopped" in proc.stderr
    assert time.monotonic() - t0 < 30, "SIGTERM ended pytest (no handler kept it running)"


@pytest.mark.serial  # it starts mpirun
def test_a_rank_killed_under_mpirun_leaves_a_folder_that_says_how_the_run_ended(tmp_path):
    """Rank 0 killed without warning (the out-of-memory killer): status says killed."""
    data = beam_scene(time={"integrator": "implicit-euler", "dt": 0.01, "steps": 400})
    path = write_scene(tmp_path / "s.toml", data)
    out = tmp_path / "out"
    env = {**os.environ, **mpi_env(), "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(["mpirun", "-n", "2", sys.executable, "-m", "solver", "run",
                             str(path), "--out", str(out)], env=env, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    summary: dict = {}
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and summary.get("steps", 0) < 3:
        try:
            summary = json.loads((out / "summary.json").read_text())
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    assert summary.get("status") == "running", summary
    os.kill(summary["pid"], signal.SIGKILL)
    proc.wait(timeout=60)
    told = run_cli("status", str(out))
    assert told.returncode == 1, told.stderr
    assert re.fullmatch(rf"{re.escape(str(out))}: killed after step \d+ \(t = \S+ s\): its "
                        rf"process {summary['pid']} is gone\n", told.stdout), told.stdout
    assert run_cli("status", str(tmp_path)).returncode == 2, "no run in that folder"
