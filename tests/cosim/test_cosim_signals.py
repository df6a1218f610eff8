"""SIGINT and SIGTERM on ``cosim run`` and ``cosim sweep``, in real processes: exit 130, the rows
so far in a readable result.csv, summary.json marked interrupted, no FMU failure, no extracted FMU
left in TMPDIR, no worker or resource tracker left behind.

The moments are reached deterministically: ``tests/pause_at.py start|loading|writing`` runs the command
with a wait there (handlers installed, FMUs loaded, or result.csv written) until the signal; mid-run,
the signal is sent when the progress output reaches a given fraction."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import TESTS, WAIT, default_signals, mock_scenario

from cosim.results import read_csv

pytestmark = pytest.mark.processes  # signals to `cosim run` and `cosim sweep` processes

BALANCE_ROWS = 11500  # balance.toml: 23 s at 2 ms


def _start(argv, tmp_path: Path, pause: str | None = None, preexec_fn=default_signals) -> tuple[subprocess.Popen, Path]:
    """``cosim ARGV`` in a process (with ``pause``: waiting at that point, tests/pause_at.py)."""
    tmpdir = tmp_path / "tmpdir"
    tmpdir.mkdir()
    env = {**os.environ, "TMPDIR": str(tmpdir), "COSIM_TMPDIR": str(tmpdir)}  # where runs extract their FMUs
    head = [str(TESTS / "pause_at.py"), pause] if pause else ["-m", "cosim"]
    p = subprocess.Popen([sys.executable, *head, *map(str, argv)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path, preexec_fn=preexec_fn)
    return p, tmpdir


def _wait_for_line(p: subprocess.Popen, predicate, seen: list[str]) -> None:
    for line in p.stderr:
        seen.append(line)
        if predicate(line):
            return
    raise AssertionError(f"the process ended before the expected output: {''.join(seen)}")


def _finish(p: subprocess.Popen, seen: list[str]) -> tuple[int, str]:
    out, err = p.communicate(timeout=WAIT)
    return p.returncode, "".join(seen) + err


def _interrupted_run(fmu_dir, tmp_path, sig, moment):
    out = tmp_path / "out"
    argv = ["run", "balance", "--fmu-dir", fmu_dir, "--no-build", "--out", out, "--no-figures"]
    pause = moment if moment in ("loading", "writing") else None
    p, tmpdir = _start(argv, tmp_path, pause)
    seen: list[str] = []
    if pause:
        _wait_for_line(p, lambda ln: f"test pause at {pause}" in ln, seen)
    else:  # mid-run: when the progress bar passes the fraction `moment` (non-terminal: a line per 10 %)
        _wait_for_line(p, lambda ln: "%" in ln and float(ln.split("%")[0].split()[-1]) >= moment, seen)
    p.send_signal(sig)
    rc, err = _finish(p, seen)
    return rc, err, out, tmpdir


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("moment", ["loading", 10.0, 50.0, "writing"])  # mid-run: >= 0.5 s left
def test_signal_at_any_moment_of_a_run(fmu_dir, tmp_path, sig, moment):
    rc, err, out, tmpdir = _interrupted_run(fmu_dir, tmp_path, sig, moment)
    assert rc == 130, err
    assert "Traceback" not in err and "fmi2DoStep" not in err and "KeyboardInterrupt" not in err, err
    assert f"interrupted by {sig.name}" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert summary["error"].startswith(f"interrupted by {sig.name}")
    cols = read_csv(out / "result.csv")
    assert not (out / "result.csv.part").exists()
    rows = len(cols["time"])
    assert rows == summary["rows"]
    if moment == "loading":
        assert rows == 0 and summary["completed"] is False
    elif moment == "writing":  # the run had finished: every row is kept, the writing completed
        assert rows == BALANCE_ROWS and summary["completed"] is True
        assert "while writing" in summary["error"]
    else:
        assert BALANCE_ROWS * moment / 100 <= rows < BALANCE_ROWS and summary["completed"] is False
        assert set(cols["mode"]) == {1.0}  # the controller never failed (mode 2) nor saw the interrupt
    assert list(tmpdir.iterdir()) == []  # the extracted FMUs were removed


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_signal_before_the_command_line_has_loaded_is_a_stop_request(fmu_dir, tmp_path, sig):
    """The entry point's first statements install the handlers: a signal while the modules load
    (here: before, paused right after the entry point's first statements) is the run's stop request, not a kill."""
    out = tmp_path / "out"
    p, tmpdir = _start(["run", "balance", "--fmu-dir", fmu_dir, "--no-build", "--out", out, "--no-figures", "-q"],
                       tmp_path, "start")
    seen: list[str] = []
    _wait_for_line(p, lambda ln: "test pause at start" in ln, seen)
    p.send_signal(sig)
    rc, err = _finish(p, seen)
    assert rc == 130, err
    assert err.strip().splitlines()[-1] == f"cosim run: interrupted by {sig.name} at t = 0 s; results so far in {out}/"
    assert json.loads((out / "summary.json").read_text())["error"] == f"interrupted by {sig.name}"
    assert list(tmpdir.iterdir()) == []


def _as_nohup_and_a_background_job() -> None:
    for s in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)


def test_started_with_the_signals_ignored_sighup_stays_ignored_and_sigterm_stops(fmu_dir, tmp_path):
    out = tmp_path / "out"
    p, tmpdir = _start(["run", "balance", "--fmu-dir", fmu_dir, "--no-build", "--out", out, "--no-figures", "-q"],
                       tmp_path, "loading", preexec_fn=_as_nohup_and_a_background_job)
    seen: list[str] = []
    _wait_for_line(p, lambda ln: "test pause at loading" in ln, seen)
    p.send_signal(signal.SIGHUP)  # ignored, as under nohup
    p.send_signal(signal.SIGINT)  # ignored, as in a shell's & job
    p.send_signal(signal.SIGTERM)  # always a stop request
    rc, err = _finish(p, seen)
    assert rc == 130, err
    assert err.strip().splitlines()[-1] == f"cosim run: interrupted by SIGTERM at t = 0 s; results so far in {out}/"
    assert list(tmpdir.iterdir()) == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_inside_the_controllers_do_step_is_not_seen_by_it(fmus, tmp_path, sig):
    """The Python controller FMU runs in the master's interpreter; the mock sends the signal from
    inside its doStep at t = 0.5 s: that step completes, the run stops before the next one."""
    scn = mock_scenario(tmp_path, fmus, duration=2.0)
    out = tmp_path / "out"
    p, tmpdir = _start(["run", scn, "--out", out, "--no-figures", "-q", "--set", "controller.signal_time=0.5",
                        "--set", f"controller.signal_number={int(sig)}"], tmp_path)
    rc, err = _finish(p, [])
    assert rc == 130, err
    assert err.strip() == f"cosim run: interrupted by {sig.name} at t = 0.502 s; results so far in {out}/"
    cols = read_csv(out / "result.csv")
    assert len(cols["time"]) == 251 and cols["samples"][-1] == 251  # the doSteps at 0 .. 0.5 s all completed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["rows"] == 251
    assert list(tmpdir.iterdir()) == []


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the worker processes")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_stops_a_sweep_and_its_workers(fmu_dir, tmp_path, sig):
    out = tmp_path / "sweep"
    argv = ["sweep", "balance", "--grid", "controller.m=5,7,9,11,13,15", "--workers", "2", "--no-figures",
            "--fmu-dir", fmu_dir, "--no-build", "--out", out]
    p, tmpdir = _start(argv, tmp_path)
    seen: list[str] = []
    _wait_for_line(p, lambda ln: "1/6 points" in ln, seen)  # the workers are running their points
    kids = _children(p.pid)
    assert len(kids) >= 3, kids  # two workers and the multiprocessing resource tracker
    p.send_signal(sig)
    rc, err = _finish(p, seen)
    assert rc == 130, err
    assert "Traceback" not in err, err
    deadline = time.monotonic() + WAIT
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert [k for k in kids if _alive(k)] == []
    assert list(tmpdir.iterdir()) == []  # the workers closed their FMUs
    lines = (out / "sweep.csv").read_text().splitlines()
    assert 2 <= len(lines) < 7  # the header and the points finished before the signal


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_cosim_build_stops_its_compilers_and_removes_their_folders(tmp_path, sig):
    """The signal reaches the cosim process only (as `kill PID` or a supervisor sends it): exit 130,
    the builder and its compilers stopped, nothing left in TMPDIR."""
    p, tmpdir = _start(["build", "--only", "native", "--out", str(tmp_path / "b")], tmp_path)
    t_end = time.monotonic() + WAIT  # the design and the builder's start take seconds, minutes on a loaded machine
    while time.monotonic() < t_end and p.poll() is None and not any(tmpdir.iterdir()):
        time.sleep(0.01)
    if not any(tmpdir.iterdir()):
        p.kill()
        out, err = p.communicate(timeout=WAIT)
        raise AssertionError(f"the build never started compiling (exit {p.returncode}): {out!r} {err!r}")
    p.send_signal(sig)
    _out, err = p.communicate(timeout=WAIT)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "cosim build: interrupted"
    deadline = time.monotonic() + WAIT  # the compilers got the signal too: they end soon after the builder
    while str(tmpdir) in (ps := subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout) \
            and time.monotonic() < deadline:
        time.sleep(0.1)
    assert str(tmpdir) not in ps  # no compiler is still working in the build's folder
    assert list(tmpdir.iterdir()) == []
