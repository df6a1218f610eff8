"""The safety supervisor and the hardware unit (in-process, with a fake backend), the real-time
clock, and the bridge's command-line errors."""

from __future__ import annotations

import csv
import math
import time

import numpy as np
import pytest

from cosim.bridge.backends import Backend
from cosim.bridge.hardware import HardwareUnit, SafetyTrip, StopRequested
from cosim.bridge.realtime import RealtimeClock, deadline_stats, format_stats
from cosim.bridge.safety import SafetyLimits, wrap
from cosim.cli import main


def test_limits():
    s = SafetyLimits(v_max=10.0, theta_limit=math.radians(90), alpha_limit=math.radians(40))
    assert s.check(15.0, 0.0, 0.0, 1) == (10.0, None)
    assert s.check(-15.0, 0.0, 0.0, 1) == (-10.0, None)
    assert s.check(3.0, 0.0, 0.0, 1) == (3.0, None)
    v, why = s.check(3.0, math.radians(95), 0.0, 0)
    assert v == 0.0 and "theta" in why
    # pendulum limit only in balance mode, on the wrapped angle
    assert s.check(3.0, 0.0, math.pi, 0) == (3.0, None)  # hanging during swing-up: fine
    v, why = s.check(3.0, 0.0, 2 * math.pi + math.radians(45), 1)
    assert v == 0.0 and "alpha" in why
    assert s.check(3.0, 0.0, -2 * math.pi + math.radians(10), 1) == (3.0, None)
    assert s.check(float("nan"), 0.0, 0.0, 1)[1].startswith("non-finite")
    off = SafetyLimits(v_max=5.0, theta_limit=0.0, alpha_limit=0.0)
    assert off.check(1.0, 10.0, 3.0, 1) == (1.0, None)
    with pytest.raises(ValueError):
        SafetyLimits(v_max=0.0)
    assert wrap(2 * math.pi + 0.1) == pytest.approx(0.1)


class FakeBackend(Backend):
    uri = "fake://rig"

    def __init__(self, angles=(0.0, 0.0)):
        self.angles, self.log = angles, []
        self.counts = (0, 0)

    def open(self):
        self.log.append("open")

    def enable(self):
        self.log.append("enable")

    def read(self):
        self.log.append("read")
        return self.angles

    def write(self, v):
        self.log.append(("write", v))

    def disable(self):
        self.log.append("disable")

    def close(self):
        self.log.append("close")


def _unit(tmp_path, angles=(0.0, 0.0), n=10):
    b = FakeBackend(angles)
    u = HardwareUnit(b, SafetyLimits(v_max=12.0, theta_limit=math.radians(30)), n=n, log_path=tmp_path / "log.csv",
                     flush_rows=3)
    u.bind(["Vm", "mode"], ["theta", "alpha"])
    clock = RealtimeClock(0.002, n, freeze_gc=False)
    clock.start()
    u.clock = clock
    u.setup(0.0, 1.0, {})
    return u, b, clock


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_unit_clips_logs_and_flushes(tmp_path):
    u, b, clock = _unit(tmp_path)
    assert b.log == ["open", "enable", "read"]
    for k in range(4):
        clock.wait(k * 0.002)
        u.sample(k, k * 0.002)
        u.in_values[:] = [20.0, 1]
        u.step(k * 0.002, 0.002)
    assert b.log[-1] == ("write", 12.0)  # clipped to v_max
    rows = _rows(tmp_path / "log.csv")
    assert len(rows) == 3  # flushed every 3 rows; the 4th is buffered
    assert float(rows[0]["Vm"]) == 12.0 and float(rows[0]["Vm_cmd"]) == 20.0 and rows[0]["mode"] == "1"
    u.close()
    assert len(_rows(tmp_path / "log.csv")) == 4
    assert b.log[-3:] == [("write", 0.0), "disable", "close"]


def test_unit_trips_to_zero_and_fault_mode(tmp_path):
    u, b, clock = _unit(tmp_path, angles=(math.radians(35), 0.0))
    clock.wait(0.0)
    u.sample(0, 0.0)
    u.in_values[:] = [5.0, 1]
    with pytest.raises(SafetyTrip, match="theta"):
        u.step(0.0, 0.002)
    assert ("write", 5.0) not in b.log and b.log[-1] == ("write", 0.0)
    row = _rows(tmp_path / "log.csv")[-1]  # flushed at once
    assert row["fault"] == "1" and row["mode"] == "2" and float(row["Vm"]) == 0.0
    u.close()


def test_unit_stop_request_writes_zero(tmp_path):
    u, b, clock = _unit(tmp_path)
    clock.wait(0.0)
    u.sample(0, 0.0)
    u.in_values[:] = [5.0, 1]
    u.stop_signal = "SIGINT"
    with pytest.raises(StopRequested):
        u.step(0.0, 0.002)
    assert ("write", 5.0) not in b.log and b.log[-1] == ("write", 0.0)
    u.close()


def test_realtime_clock_paces_and_restores_gc():
    import gc

    was = gc.isenabled()
    c = RealtimeClock(0.002, 50)
    c.start()
    assert not gc.isenabled()
    for k in range(50):
        c.wait(k * 0.002)
    elapsed = time.perf_counter() - c.t0
    c.restore()
    assert gc.isenabled() == was
    assert c.k == 49
    assert elapsed >= 0.098
    assert np.all(c.woke[:50] >= c.deadline[:50] - 1e-9)  # never early: sleep, then spin to the deadline
    s = deadline_stats(0.002, c.woke, c.deadline, c.woke[:50], np.zeros(50), np.zeros(50), c.woke[:50] + 1e-4)
    assert s["cycles"] == 50 and "misses" in format_stats(s)


def test_cli_errors_are_one_line(tmp_path, capsys):
    fmu = tmp_path / "fake.fmu"
    fmu.write_bytes(b"not an fmu")
    assert main(["bridge", "--hardware", "serial:/dev/tty0", "--fmu", str(fmu), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown hardware" in err
    assert main(["bridge", "--hardware", "udp://127.0.0.1:1", "--fmu", str(tmp_path / "missing.fmu")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["bridge", "--hardware", "udp://127.0.0.1:1", "--fmu", str(fmu), "--out", str(tmp_path),
                 "--set", "plant.alpha0=1"]) == 2
    assert "controller parameters only" in capsys.readouterr().err
    assert main(["emulate", "--listen", "udp://10.0.0.1:5000"]) == 2
    assert "loopback" in capsys.readouterr().err
