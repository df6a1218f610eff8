"""Bridge mode end to end: `cosim emulate` and `cosim bridge` as separate processes on loopback UDP.

Balance and swing-up runs (20 s, concurrently), the emulator killed mid-run, SIGINT to the bridge, and
an angle-limit trip."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import ROOT, WAIT, default_signals, read_log, start_bridge, wait_rows
from support import EmulatorProcess as Emulator

pytestmark = pytest.mark.processes  # `cosim emulate` and `cosim bridge` as processes

# ---------------------------------------------------------------- tests
STEP = 0.002
# Long runs on a shared 2-core VM: tolerate host stalls, and take SCHED_FIFO where permitted (never required).
RT = ["--priority", "50"]
ROBUST = ["--timeout", "0.1", "--watchdog", "0.2", *RT]


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _check_log(path: Path, duration: float):
    header, rows = read_log(path)
    col = {c: i for i, c in enumerate(header)}
    n = len(rows)
    assert abs(n - duration / STEP) <= 2, n
    t = [r[col["time"]] for r in rows]
    assert t[0] == 0.0
    gaps = [b - a for a, b in zip(t, t[1:], strict=False)]
    assert min(gaps) > 0 and max(gaps) < 1.5 * STEP, (min(gaps), max(gaps))  # every sample, in order
    wall = [r[col["wall_time"]] for r in rows]
    assert all(b >= a for a, b in zip(wall, wall[1:], strict=False))
    return col, rows


def test_balance_and_swing_up_on_the_emulator(fmu_dir, tmp_path):
    """Two emulators and two bridges at once (20 s each): balance from near upright, and swing-up from
    hanging then balance."""
    duration = 20.0
    emu_b = Emulator(fmu_dir, ["alpha0=0.05"], tmp_path / "emu_b.json")
    emu_s = Emulator(fmu_dir, ["alpha0=3.141592653589793"], tmp_path / "emu_s.json")
    try:
        br_b = start_bridge(fmu_dir, emu_b.uri, tmp_path / "b", duration, ["controller.start_mode=1"], ROBUST)
        br_s = start_bridge(fmu_dir, emu_s.uri, tmp_path / "s", duration, ["controller.start_mode=0"], ROBUST)
        out_b, err_b = br_b.communicate(timeout=WAIT)
        out_s, err_s = br_s.communicate(timeout=WAIT)
    finally:
        emu_b.stop()
        emu_s.stop()
    for rc, out, err in ((br_b.returncode, out_b, err_b), (br_s.returncode, out_s, err_s)):
        assert rc == 0, err
        assert "deadline statistics:" in out and "misses" in out and "jitter p99" in out, out
        assert "cosim bridge: done" in err and "0 V confirmed by the rig" in err
    # balance: mode 1 throughout, pendulum close to upright
    col, rows = _check_log(tmp_path / "b" / "bridge.csv", duration)
    assert {r[col["mode"]] for r in rows} == {1.0}
    last = rows[-int(10.0 / STEP):]
    assert max(abs(_wrap(r[col["alpha"]])) for r in last) < math.radians(5)
    assert max(abs(r[col["theta"]]) for r in last) < math.radians(20)
    # swing-up: starts hanging in swing-up mode, ends balancing upright
    col, rows = _check_log(tmp_path / "s" / "bridge.csv", duration)
    assert rows[0][col["mode"]] == 0.0 and abs(_wrap(rows[0][col["alpha"]])) > 3.0
    last = rows[-int(3.0 / STEP):]
    assert {r[col["mode"]] for r in last} == {1.0}
    assert max(abs(_wrap(r[col["alpha"]])) for r in last) < math.radians(10)
    summary = json.loads((tmp_path / "s" / "bridge_summary.json").read_text())
    assert summary["deadline"]["cycles"] == len(rows)
    run = summary["run"]  # the master's Result, summarized as cosim run does
    assert run["rows"] == len(rows) and run["completed"] and run["catch_time"] > 0
    assert 0 < run["balance_fraction"] < 1 and run["timing"]["controller"]["doStep_p50_us"] > 0
    for status in (tmp_path / "emu_b.json", tmp_path / "emu_s.json"):
        assert _status(status)["voltage_at_disable"] == 0.0


def test_emulator_killed_stops_the_bridge(fmu_dir, tmp_path):
    emu = Emulator(fmu_dir, ["alpha0=0.05"])
    br = start_bridge(fmu_dir, emu.uri, tmp_path, 30.0, ["controller.start_mode=1"], ["--timeout", "0.02", *RT])
    try:
        seen = wait_rows(tmp_path / "bridge.csv", 500, WAIT)
        assert seen >= 500
        t_kill = time.monotonic()
        emu.proc.kill()
        _out, err = br.communicate(timeout=WAIT)
        elapsed = time.monotonic() - t_kill
    finally:
        emu.stop()
        if br.poll() is None:
            br.kill()
    assert br.returncode == 4, err
    assert "cosim bridge: fault: hardware fault" in err and "0 V sent but NOT confirmed" in err
    # stopped by the 20 ms timeout, long before the 30 s run's end (idle: within 0.12 s; a loaded machine is slower)
    assert elapsed < 10.0, elapsed
    header, rows = read_log(tmp_path / "bridge.csv")
    assert len(rows) >= seen
    t = [r[0] for r in rows]
    assert all(abs(b - a - STEP) < 1e-9 for a, b in zip(t, t[1:], strict=False))
    print(f"kill -> exit {elapsed * 1e3:.0f} ms, {len(rows)} rows")


def test_sigint_leaves_zero_volts_and_angle_limit_trips(fmu_dir, tmp_path):
    # SIGINT to the bridge: the last voltage the emulator received is 0
    emu = Emulator(fmu_dir, ["alpha0=0.05"], tmp_path / "emu.json")
    # angle-limit trip: the arm starts beyond a tight limit
    emu_t = Emulator(fmu_dir, ["alpha0=0.05", "theta0=0.5"], tmp_path / "emu_t.json")
    try:
        br = start_bridge(fmu_dir, emu.uri, tmp_path / "int", 30.0, ["controller.start_mode=1"], ROBUST)
        br_t = start_bridge(fmu_dir, emu_t.uri, tmp_path / "trip", 30.0, ["controller.start_mode=1"],
                            ROBUST + ["--theta-limit", "20"])
        assert wait_rows(tmp_path / "int" / "bridge.csv", 500, WAIT) >= 500
        br.send_signal(signal.SIGINT)
        _out, err = br.communicate(timeout=WAIT)
        _out_t, err_t = br_t.communicate(timeout=WAIT)
    finally:
        _rc, emu_out, _e = emu.stop()
        _rc, emu_t_out, _e = emu_t.stop()
    assert br.returncode == 130, err
    assert "stopped by SIGINT" in err
    status = json.loads((tmp_path / "emu.json").read_text())
    assert status["last_received_voltage"] == 0.0 and status["voltage_applied"] == 0.0
    assert status["voltage_at_disable"] == 0.0 and "0 V confirmed by the rig" in err
    assert "last received voltage 0 V" in emu_out
    # trip
    assert br_t.returncode == 3, err_t
    assert "safety trip" in err_t and "theta" in err_t
    header, rows = read_log(tmp_path / "trip" / "bridge.csv")
    col = {c: i for i, c in enumerate(header)}
    assert rows[-1][col["fault"]] == 1 and rows[-1][col["mode"]] == 2 and rows[-1][col["Vm"]] == 0.0
    status_t = json.loads((tmp_path / "emu_t.json").read_text())
    assert status_t["voltage_applied"] == 0.0 and status_t["last_received_voltage"] in (0.0, None)
    assert status_t["voltage_at_disable"] == 0.0 and "0 V confirmed by the rig" in err_t
    assert "last received voltage" in emu_t_out


# ---------------------------------------------------------------- faults: every exit path ends at 0 V *applied*
def _status(path: Path) -> dict:
    return json.loads(path.read_text())


def _after_gap(path: Path, gap: float) -> tuple[list[float], dict]:
    """Wall times of the rows after the first wall-clock gap longer than ``gap`` s."""
    header, rows = read_log(path)
    col = {c: i for i, c in enumerate(header)}
    wall = [r[col["wall_time"]] for r in rows]
    i = next((i for i in range(1, len(wall)) if wall[i] - wall[i - 1] > gap), len(wall))
    return wall[i:], col


def _bridge_under(fmu_dir, tmp_path, action, *, extra: list[str], duration: float, rows: int = 500):
    """A balancing bridge against the emulator; ``action(bridge_process)`` once ``rows`` rows are
    logged; returns the bridge's exit code and stderr."""
    emu = Emulator(fmu_dir, ["alpha0=0.05"], tmp_path / "emu.json")
    br = start_bridge(fmu_dir, emu.uri, tmp_path / "b", duration, ["controller.start_mode=1"], extra)
    try:
        assert wait_rows(tmp_path / "b" / "bridge.csv", rows, 30) >= rows
        action(br)
        _out, err = br.communicate(timeout=WAIT)
    finally:
        emu.stop()
        if br.poll() is None:
            br.kill()
    return br.returncode, err


def _stalled_bridge(fmu_dir, tmp_path, *, watchdog: float, stall: float, duration: float) -> tuple[int, str]:
    """The bridge SIGSTOPped for ``stall`` s mid-run."""
    def stall_it(br):
        br.send_signal(signal.SIGSTOP)
        time.sleep(stall)
        br.send_signal(signal.SIGCONT)

    return _bridge_under(fmu_dir, tmp_path, stall_it, extra=["--watchdog", str(watchdog), "--timeout", "0.1", *RT],
                         duration=duration)


def test_a_stall_is_cut_by_the_rig_watchdog_and_never_replayed(fmu_dir, tmp_path):
    """SIGSTOP the bridge for 300 ms: the rig's 50 ms watchdog cuts to 0 V, the bridge sees the
    watchdog flag at its next read and ends (exit 4) without replaying the missed samples."""
    rc, err = _stalled_bridge(fmu_dir, tmp_path, watchdog=0.05, stall=0.3, duration=30.0)
    assert rc == 4, err
    assert "hardware fault" in err and "watchdog expired" in err
    after, _col = _after_gap(tmp_path / "b" / "bridge.csv", 0.2)
    assert len(after) <= 2, (after, err)  # no catch-up burst
    status = _status(tmp_path / "emu.json")
    assert status["watchdog_trips"] == 1 and status["voltage_at_disable"] == 0.0 and status["voltage_applied"] == 0.0


def test_missed_deadlines_are_skipped_not_replayed(fmu_dir, tmp_path):
    """SIGSTOP the bridge for 100 ms under a 1 s watchdog: the loop resumes at the next deadline of
    the wall clock with a fresh sample; the skipped deadlines are counted."""
    rc, err = _stalled_bridge(fmu_dir, tmp_path, watchdog=1.0, stall=0.1, duration=4.0)
    assert rc == 0, err
    header, rows = read_log(tmp_path / "b" / "bridge.csv")
    late = [r[header.index("lateness_us")] for r in rows]
    # no burst: a replay would run ~50 cycles in a row more than a step after their deadlines; an
    # isolated preemption of the loaded test machine may still make one cycle that late
    assert sum(1 for x in late if x > 2000) <= 3, sorted(late)[-5:]
    after, _col = _after_gap(tmp_path / "b" / "bridge.csv", 0.05)
    assert len(after) > 100  # and the run went on after the stall
    summary = _status(tmp_path / "b" / "bridge_summary.json")
    assert summary["deadline"]["skipped_deadlines"] >= 40 and summary["deadline"]["skip_events"] >= 1
    assert summary["zero_volts_confirmed"] is True
    assert _status(tmp_path / "emu.json")["voltage_at_disable"] == 0.0


def test_a_second_bridge_is_refused_and_the_first_ends_at_zero(fmu_dir, tmp_path):
    emu = Emulator(fmu_dir, ["alpha0=0.05"], tmp_path / "emu.json")
    first = start_bridge(fmu_dir, emu.uri, tmp_path / "first", 8.0, ["controller.start_mode=1"], ROBUST)
    try:
        assert wait_rows(tmp_path / "first" / "bridge.csv", 200, WAIT) >= 200
        second = start_bridge(fmu_dir, emu.uri, tmp_path / "second", 2.0, ["controller.start_mode=1"], ROBUST)
        _out2, err2 = second.communicate(timeout=WAIT)
        _out1, err1 = first.communicate(timeout=WAIT)
    finally:
        emu.stop()
        for p in (first,):
            if p.poll() is None:
                p.kill()
    assert second.returncode == 4, err2
    assert "in use by another session" in err2 and "the rig was never enabled" in err2
    assert first.returncode == 0, err1
    assert "cosim bridge: done" in err1 and "0 V confirmed by the rig" in err1
    status = _status(tmp_path / "emu.json")
    assert status["refused_busy"] >= 1 and status["voltage_at_disable"] == 0.0 and status["last_received_voltage"] == 0


def test_hardware_timeout_still_gets_zero_applied(fmu_dir, tmp_path):
    """The rig freezes for 200 ms (SIGSTOP): the bridge times out (exit 4) and resends 0 V until the
    rig, resumed, confirms it; the 0 V, sent long after the last READ, is applied before DISABLE."""
    emu = Emulator(fmu_dir, ["alpha0=0.05"], tmp_path / "emu.json")
    br = start_bridge(fmu_dir, emu.uri, tmp_path / "b", 30.0, ["controller.start_mode=1"],
                      ["--watchdog", "1.0", "--timeout", "0.02", *RT])
    try:
        assert wait_rows(tmp_path / "b" / "bridge.csv", 500, WAIT) >= 500
        emu.proc.send_signal(signal.SIGSTOP)
        time.sleep(0.2)
        emu.proc.send_signal(signal.SIGCONT)
        _out, err = br.communicate(timeout=WAIT)
    finally:
        emu.proc.send_signal(signal.SIGCONT)
        emu.stop()
        if br.poll() is None:
            br.kill()
    assert br.returncode == 4, err
    assert "no answer from the rig" in err and "0 V confirmed by the rig, amplifier disabled" in err
    status = _status(tmp_path / "emu.json")
    assert status["watchdog_trips"] == 0  # 0 V came from the bridge's command, not from the watchdog
    assert status["last_received_voltage"] == 0.0 and status["voltage_at_disable"] == 0.0


@pytest.fixture
def small_disk(tmp_path):
    """A 48 KiB tmpfs (needs root, as CI has): a disk that fills up mid-run."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


def test_disk_full_stops_at_zero_and_keeps_whole_rows(fmu_dir, tmp_path, small_disk):
    emu = Emulator(fmu_dir, ["alpha0=0.05"], tmp_path / "emu.json")
    br = start_bridge(fmu_dir, emu.uri, small_disk, 30.0, ["controller.start_mode=1"], ROBUST)
    try:
        _out, err = br.communicate(timeout=WAIT)
    finally:
        emu.stop()
    assert br.returncode == 1, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("cosim bridge: error: log failure") and "No space left on device" in last
    assert "0 V confirmed by the rig" in last
    header, rows = read_log(small_disk / "bridge.csv")  # every row whole and readable
    assert len(rows) >= 50 and all(len(r) == len(header) for r in rows)
    summary = _status(small_disk / "bridge_summary.json")
    assert summary["exit_code"] == 1 and summary["rows"] == len(rows)
    assert _status(tmp_path / "emu.json")["voltage_at_disable"] == 0.0


def test_sigterm_while_loading_leaves_no_temporary_folders(fmu_dir, tmp_path):
    """SIGTERM as soon as the controller FMU is being extracted: exit 130, the rig never driven,
    nothing left in TMPDIR."""
    emu = Emulator(fmu_dir, ["alpha0=0.05"], tmp_path / "emu.json")
    tmp = tmp_path / "tmpdir"
    tmp.mkdir()
    cmd = [sys.executable, "-m", "cosim", "bridge", "--hardware", emu.uri, "--fmu",
           str(fmu_dir / "IHMPCController.fmu"), "--duration", "5", "--out", str(tmp_path / "b")]
    br = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          env={**os.environ, "TMPDIR": str(tmp), "COSIM_TMPDIR": str(tmp)}, preexec_fn=default_signals)
    try:
        t_end = time.monotonic() + WAIT
        while not any(tmp.iterdir()) and time.monotonic() < t_end and br.poll() is None:
            time.sleep(0.005)
        assert any(tmp.iterdir()), "the bridge never extracted its FMU"
        br.send_signal(signal.SIGTERM)
        _out, err = br.communicate(timeout=WAIT)
    finally:
        emu.stop()
        if br.poll() is None:
            br.kill()
    assert br.returncode == 130, err
    assert "stopped by SIGTERM" in err
    assert list(tmp.iterdir()) == []
    status = _status(tmp_path / "emu.json")
    assert status["last_received_voltage"] in (0.0, None) and status["voltage_at_disable"] in (0.0, None)


def test_sighup_stops_the_bridge_at_zero(fmu_dir, tmp_path):
    """The terminal or ssh session closes (SIGHUP): handled like SIGINT and SIGTERM."""
    rc, err = _bridge_under(fmu_dir, tmp_path, lambda br: br.send_signal(signal.SIGHUP), extra=ROBUST,
                            duration=30.0, rows=300)
    assert rc == 130, err
    assert "stopped by SIGHUP" in err and "0 V confirmed by the rig, amplifier disabled" in err
    status = _status(tmp_path / "emu.json")
    assert status["voltage_at_disable"] == 0.0 and status["enabled"] is False
    assert _status(tmp_path / "b" / "bridge_summary.json")["exit_code"] == 130


def test_a_stalled_bridge_warns_early_with_what_to_try(fmu_dir, tmp_path):
    """The bridge stopped for 0.2 s (SIGSTOP) early in its run, as a busy machine stalls it: it skips the
    deadlines that passed and warns at its next check (every 0.5 s of loop time), naming --priority and
    --cpu; the run goes on (a watchdog of 1 s, no trip limits)."""
    emu = Emulator(fmu_dir, ["alpha0=0.05"])
    br = start_bridge(fmu_dir, emu.uri, tmp_path, 2.0, ["controller.start_mode=1"],
                      ["--timeout", "0.5", "--watchdog", "1.0", "--alpha-limit", "0", "--theta-limit", "0"])
    try:
        assert wait_rows(tmp_path / "bridge.csv", 50, WAIT) >= 50
        br.send_signal(signal.SIGSTOP)
        time.sleep(0.2)
        br.send_signal(signal.SIGCONT)
        out, err = br.communicate(timeout=WAIT)
    finally:
        emu.stop()
    assert br.returncode == 0, err
    warnings = [ln for ln in err.splitlines() if "cosim bridge: warning:" in ln]
    assert len(warnings) == 1, err  # once
    w = warnings[0]
    assert "this machine is too busy for a 2 ms loop" in w and "--priority 80" in w and "--cpu N" in w, w
    summary = _status(tmp_path / "bridge_summary.json")
    assert summary["deadline"]["skipped_deadlines"] >= 50  # 0.2 s at 2 ms, at least half of it seen as a stall
    header, rows = read_log(tmp_path / "bridge.csv")
    col = {c: i for i, c in enumerate(header)}
    wall = [r[col["wall_time"]] for r in rows]  # loop time (s after t0): a stall is a gap in it
    stall = next(a for a, b in zip(wall, wall[1:], strict=False) if b - a > 0.05)
    warned_at = float(w.split("deadlines (")[1].split(" s)")[0])
    assert warned_at <= max(0.5, stall + 0.3) + 0.5 + 0.01, (stall, warned_at)  # the first check after it


def test_each_new_session_starts_from_the_initial_state_and_the_summary_has_the_limits(fmu_dir, tmp_path):
    """Two bridge runs, one after the other, on one emulator: the second meets the pendulum as the first
    did (the emulator resets the plant for a new session), not where the first left it; the summary
    carries the controller's input limits."""
    emu = Emulator(fmu_dir, ["alpha0=0.05", "theta0=0.3"], tmp_path / "emu.json")
    try:
        for run in ("a", "b"):
            br = start_bridge(fmu_dir, emu.uri, tmp_path / run, 1.0, ["controller.start_mode=1"], ROBUST)
            _out, err = br.communicate(timeout=WAIT)
            assert br.returncode == 0, err
    finally:
        emu.stop()
    logs = {}
    for run in ("a", "b"):
        header, rows = read_log(tmp_path / run / "bridge.csv")
        col = {c: i for i, c in enumerate(header)}
        logs[run] = [(r[col["counts_theta"]], r[col["counts_alpha"]]) for r in rows]
    assert logs["a"][0] == logs["b"][0]  # the same first READ: the plant frozen at its initial state
    assert logs["a"][-1][0] != logs["a"][0][0]  # the first run moved the arm (theta0 = 0.3 rad, set point 0)
    assert _status(tmp_path / "emu.json")["plant_resets"] == 1
    limits = _status(tmp_path / "b" / "bridge_summary.json")["run"]["steady_balance"]["limits"]
    assert limits == {"du_max": pytest.approx(1.0), "u_min": pytest.approx(-12.0), "u_max": pytest.approx(12.0)}
