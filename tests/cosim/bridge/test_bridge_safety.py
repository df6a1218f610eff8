"""The safety supervisor, the hardware unit and the bridge's log (in-process, with a fake backend),
the real-time clock, and the bridge's command-line errors."""

from __future__ import annotations

import csv
import math
import time

import numpy as np
import pytest
from support import FakeRig, assert_one_line_error, run_cli

from cosim.bridge.backends import Backend
from cosim.bridge.hardware import HardwareUnit, SafetyTrip, StopRequested
from cosim.bridge.log import DONE, BridgeLog, LogWriteError
from cosim.bridge.safety import SafetyLimits, wrap
from cosim.bridge.stats import deadline_stats, format_stats
from cosim.cli import main
from cosim.clock import RealtimeClock
from cosim.errors import UserError
from cosim.master import Result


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

    def enable(self, should_stop=None):
        self.log.append("enable")
        self.ever_enabled = True

    def read(self):
        self.log.append("read")
        return self.angles

    def write(self, v):
        self.log.append(("write", v))

    def disable(self):
        self.log.append("disable")

    def close(self):
        self.log.append("close")


class Stop:
    signal = None

    def __call__(self):
        return self.signal is not None


class Loop:
    """What the master does with the hardware unit and the log, one sample at a time: the clock
    releases the step, the rig is sampled, the row recorded, the rig steps."""

    def __init__(self, tmp_path, angles=(0.0, 0.0), n=10, log_path=None):
        self.backend = FakeBackend(angles)
        self.stop = Stop()
        self.hw = HardwareUnit(self.backend, SafetyLimits(v_max=12.0, theta_limit=math.radians(30)), stop=self.stop)
        self.hw.bind(["Vm", "mode"], ["theta", "alpha"])
        self.log = BridgeLog(log_path or tmp_path / "log.csv", self.hw, n, flush_rows=3)
        self.clock = RealtimeClock(step=0.002, idle=self.log.idle)
        cols = ["theta", "alpha", "Vm", "mode"]
        self.res = Result(columns=cols, refs=cols, time=0.002 * np.arange(n), data=np.full((n, 4), np.nan),
                          clock=self.clock, step_times={"controller": np.full(n, 5e-6)})
        self.log.open()
        self.hw.setup(0.0, 1.0, {})
        assert self.backend.log == []  # the rig is acquired only once every other unit is initialized
        self.hw.exit_initialization()
        self.log.start(self.res)
        self.clock.start()

    def step(self, k, vm, mode=1):
        self.clock.wait(k * 0.002)
        theta, alpha = self.hw.sample(k, k * 0.002)
        self.res.data[k] = (theta, alpha, vm, mode)
        self.res.n_rows = k + 1
        self.hw.in_values[:] = [vm, mode]
        self.hw.step(k * 0.002, 0.002)

    def finish(self):
        self.hw.close()
        self.log.finish(self.res)


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_unit_clips_logs_and_flushes(tmp_path):
    loop = Loop(tmp_path)
    b = loop.backend
    assert b.log == ["open", "enable", "read"]
    for k in range(5):
        loop.step(k, 20.0)
    assert b.log[-1] == ("write", 12.0)  # clipped to v_max
    rows = _rows(tmp_path / "log.csv")
    assert len(rows) == 3  # a row is whole once its voltage is written; flushed every 3 rows
    assert float(rows[0]["Vm"]) == 12.0 and float(rows[0]["Vm_cmd"]) == 20.0 and rows[0]["mode"] == "1"
    assert float(rows[2]["time"]) == 0.004 and float(rows[0]["controller_us"]) == 5.0
    loop.finish()
    rows = _rows(tmp_path / "log.csv")
    assert len(rows) == 5 and loop.log.rows == 5 and loop.log.cycles == 5
    assert b.log[-3:] == [("write", 0.0), "disable", "close"]
    t = loop.log.timing
    assert np.all(t[:5, DONE] > 0) and np.all(np.diff(t[:5, DONE]) > 0)
    assert loop.log.stats(0.002)["cycles"] == 5


def test_unit_trips_to_zero_and_fault_mode(tmp_path):
    loop = Loop(tmp_path, angles=(math.radians(35), 0.0))
    with pytest.raises(SafetyTrip, match="theta"):
        loop.step(0, 5.0)
    b = loop.backend
    assert ("write", 5.0) not in b.log and b.log[-1] == ("write", 0.0)
    loop.finish()
    row = _rows(tmp_path / "log.csv")[-1]
    assert row["fault"] == "1" and row["mode"] == "2" and float(row["Vm"]) == 0.0 and float(row["Vm_cmd"]) == 5.0


def test_unit_stop_request_writes_zero(tmp_path):
    loop = Loop(tmp_path)
    loop.stop.signal = "SIGINT"
    with pytest.raises(StopRequested):
        loop.step(0, 5.0)
    b = loop.backend
    assert ("write", 5.0) not in b.log and b.log[-1] == ("write", 0.0)
    loop.finish()
    assert float(_rows(tmp_path / "log.csv")[-1]["Vm"]) == 0.0


def _released(clock, times):
    """(deadline, woke) of each step released at ``times`` (s after the start)."""
    out = []
    for t in times:
        clock.wait(t)
        out.append((clock.deadline, clock.woke))
    return np.array(out)


def test_realtime_clock_paces_and_restores_gc():
    import gc

    was = gc.isenabled()
    idle = []
    c = RealtimeClock(step=0.002, spin=3e-4, strict=True, idle=lambda: idle.append(1))
    c.start()
    assert not gc.isenabled()
    dw = _released(c, [k * 0.002 for k in range(50)])
    elapsed = time.perf_counter() - c.t0
    c.restore()
    assert gc.isenabled() == was and len(idle) == 50
    assert elapsed >= 0.098
    assert np.all(dw[:, 1] >= dw[:, 0] - 1e-9)  # never early: sleep, then spin to the deadline
    grid = dw[:, 0] / 0.002  # on the grid of the step, in order (a stall of the host may skip some)
    assert np.allclose(grid, np.round(grid)) and np.all(np.diff(grid) > 1 - 1e-6)
    timing = np.column_stack([dw, dw[:, 1], np.zeros(50), np.zeros(50), dw[:, 1] + 1e-4])
    s = deadline_stats(0.002, timing)
    late = dw[:, 1] - dw[:, 0]
    assert s["cycles"] == 50 and s["misses"] == np.count_nonzero(late + 1e-4 > 0.002)
    assert s["wake_late_max_us"] == pytest.approx(late.max() * 1e6) and "misses" in format_stats(s)


@pytest.mark.parametrize("latency, fit", [(0.3e-3, 0), (0.9e-3, 0), (1.1e-3, 1), (2.4e-3, 1), (6.2e-3, 3)])
def test_deadline_stats_say_which_io_delay_fits_the_link(latency, fit):
    deadlines = np.arange(20) * 0.002
    timing = np.column_stack([deadlines, deadlines, deadlines, np.zeros(20), np.zeros(20), deadlines + latency])
    s = deadline_stats(0.002, timing)
    assert s["io_delay_fit"] == fit and f"controller io_delay that fits: {fit}" in format_stats(s)


def test_realtime_clock_at_a_speed_catches_up_without_skipping():
    """``cosim run --realtime 2``: half the wall time per step; late steps run at once, none skipped."""
    c = RealtimeClock(2.0)
    c.start()
    dw = _released(c, [0.0, 0.01])
    assert dw[1, 0] == pytest.approx(0.005) and dw[1, 1] >= 0.005
    time.sleep(0.03)
    dw = _released(c, [0.02, 0.03])
    assert c.skipped == 0 and c.overruns >= 2 and c.max_late > 0.01
    assert dw[:, 0] == pytest.approx([0.01, 0.015])
    with pytest.raises(UserError, match=r"speed must be within \[0.001, 1e\+06\]"):
        RealtimeClock(0.0)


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


def test_realtime_clock_skips_missed_deadlines_after_a_stall():
    c = RealtimeClock(step=0.002)
    c.start()
    dw = list(_released(c, [0.0, 0.002]))
    time.sleep(0.05)  # a 50 ms stall: about 25 deadlines pass
    dw += list(_released(c, [0.004, 0.006]))
    dw = np.array(dw)
    assert c.skipped >= 20 and c.skip_events >= 1  # (a loaded host may stall the loop once more)
    # the cycle after the stall runs at a future deadline of the same grid, not at once
    assert dw[2, 0] >= 0.05 and dw[2, 1] >= dw[2, 0] - 1e-9
    grid = dw[:, 0] / 0.002
    assert np.allclose(grid, np.round(grid)) and dw[3, 0] - dw[2, 0] >= 0.002 - 1e-9
    timing = np.column_stack([dw, dw[:, 1], np.zeros(4), np.zeros(4), dw[:, 1] + 1e-4])
    s = deadline_stats(0.002, timing, c.skipped, c.skip_events)
    assert s["skipped_deadlines"] == c.skipped
    assert s["jitter_max_us"] < (dw[2, 0] - dw[1, 0]) / 2 * 1e6  # the skip (>= 48 ms) is not jitter
    assert f"{c.skipped} deadlines skipped in {c.skip_events} stalls" in format_stats(s)


def test_the_log_stops_the_run_when_it_cannot_be_written(tmp_path):
    full = tmp_path / "full.csv"
    full.symlink_to("/dev/full")  # every write: ENOSPC, as on a full disk
    hw = HardwareUnit(FakeBackend(), SafetyLimits())
    with pytest.raises(LogWriteError, match="No space left on device"):  # before the rig is touched
        BridgeLog(full, hw, 10).open()
    assert hw.backend.log == []
    # the disk fills up mid-run: the rows written so far stay whole
    loop = Loop(tmp_path)
    for k in range(4):  # rows 0-2 written as sample 3 starts
        loop.step(k, 3.0)
    loop.log._file.close()
    loop.log._file = open("/dev/full", "w")  # noqa: SIM115
    with pytest.raises(LogWriteError, match="No space left on device"):
        for k in range(4, 10):
            loop.step(k, 3.0)
    loop.finish()
    assert loop.log.rows == 3 and len(_rows(tmp_path / "log.csv")) == 3 and loop.log.error is None
    assert loop.hw.stop_report.zero_confirmed and loop.backend.log[-3:] == [("write", 0.0), "disable", "close"]


BAD_OPTIONS = [
    (["--v-max", "0"], "--v-max must be in (0, 12] V"),
    (["--v-max", "-5"], "--v-max must be in (0, 12] V"),
    (["--v-max", "nan"], "--v-max must be in"),
    (["--v-max", "11", "--rig", "qube-servo2"], "above the qube-servo2 rig's amplifier limit of 10 V"),
    (["--watchdog", "-1"], "--watchdog must be in [0.005, 1] s"),
    (["--watchdog", "100"], "--watchdog must be in [0.005, 1] s"),
    (["--timeout", "0"], "--timeout must be in"),
    (["--spin", "-3"], "--spin must be in [0, 2000] us"),
    (["--spin", "inf"], "--spin must be in"),
    (["--duration", "-1"], "--duration must be in (0, 3600] s"),
    (["--duration", "nan"], "--duration must be in"),
    (["--duration", "1e-9"], "shorter than one sample (2 ms)"),
    (["--theta-limit", "-10"], "--theta-limit must be in [0, 360] deg"),
    (["--theta-ref", "2", "--theta-limit", "90"], "beyond the arm limit"),
    (["--priority", "0"], "--priority must be in [1, 99]"),
    (["--cpu", "abc"], "--cpu 'abc': expected CPU numbers"),
    (["--cpu", "99"], "no CPU 99 here"),
]


@pytest.mark.parametrize("extra, message", BAD_OPTIONS)
def test_bridge_options_out_of_range_are_one_line(tmp_path, capsys, extra, message):
    fmu = tmp_path / "fake.fmu"
    fmu.write_bytes(b"not an fmu")
    argv = ["bridge", "--hardware", "udp://127.0.0.1:1", "--fmu", str(fmu), "--out", str(tmp_path / "o"), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


@pytest.mark.parametrize("extra, message", [
    (["--v-max", "-5"], "--v-max must be in (0, 12] V"),
    (["--v-max", "0"], "--v-max must be in (0, 12] V"),
    (["--watchdog", "0"], "--watchdog must be in"),
    (["--watchdog", "nan"], "--watchdog must be in"),
    (["--step", "0"], "--step must be in [0.0001, 0.01] s"),
    (["--step", "-0.002"], "--step must be in"),
    (["--max-age", "inf"], "--max-age must be in"),
    (["--duration", "0"], "--duration must be in (0, 604800] s"),
    (["--encoder-theta", "0"], "--encoder-theta must be in [4, 4.1943e+06] counts/rev"),
    (["--encoder-alpha", "-4096"], "--encoder-alpha must be in"),
    (["--session-timeout", "0"], "--session-timeout must be in"),
    (["--listen", "udp://127.0.0.1"], "no port"),
])
def test_emulator_options_out_of_range_are_one_line(plant_fmu, capsys, extra, message, tmp_path, monkeypatch):
    scratch = _scratch(tmp_path, monkeypatch)
    assert main(["emulate", "--fmu", str(plant_fmu), "--listen", "udp://127.0.0.1:0", *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert list(scratch.iterdir()) == []  # nothing extracted is left behind


def _scratch(tmp_path, monkeypatch):
    """A private folder for the FMUs a run extracts (cosim.fmu_file.scratch_dir)."""
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setenv("COSIM_TMPDIR", str(scratch))
    return scratch


def test_emulator_bad_set_and_status_leave_nothing_behind(plant_fmu, tmp_path, capsys, monkeypatch):
    fmu = plant_fmu
    scratch = _scratch(tmp_path, monkeypatch)
    assert main(["emulate", "--fmu", str(fmu), "--listen", "udp://127.0.0.1:0", "--set", "no_such=1"]) == 2
    assert "no_such" in capsys.readouterr().err
    assert main(["emulate", "--fmu", str(fmu), "--listen", "udp://127.0.0.1:0",
                 "--status", str(tmp_path / "missing" / "status.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--status" in err and "cannot write" in err
    assert list(scratch.iterdir()) == []


@pytest.mark.parametrize("uri, message", [
    ("quanser:q8_usb:0?watchdog=abc", "watchdog='abc' is not a number of seconds"),
    ("quanser:q8_usb:0?watchdog=50", "watchdog must be in [0.005, 1] s"),
    ("quanser:q8_usb:0?enable_do=x", "enable_do='x' is not a digital channel number"),
    ("quanser:q8_usb:0?ao=-1", "ao='-1' is not a channel number"),
])
def test_quanser_uri_options_are_checked(uri, message):
    from cosim.bridge.backends import EncoderMap, open_backend
    from cosim.errors import UserError

    with pytest.raises(UserError) as e:
        open_backend(uri, EncoderMap())
    assert message in str(e.value)


def test_a_rig_contradicting_its_board_is_refused(tmp_path, capsys):
    fmu = tmp_path / "fake.fmu"
    fmu.write_bytes(b"not an fmu")
    argv = ["bridge", "--hardware", "quanser:qube_servo2_usb:0", "--rig", "srv02-rotpen", "--fmu", str(fmu),
            "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--rig srv02-rotpen contradicts the hardware" in err and "qube-servo2" in err


def test_a_second_bridge_cannot_take_a_running_bridges_output(tmp_path):
    from cosim.bridge.bridge import claim_output
    from cosim.errors import UserError

    out = tmp_path / "out"
    lock, summary = claim_output(out, out / "bridge.csv")
    (out / "bridge.csv").write_text("time\n0.0\n")
    with pytest.raises(UserError, match="another bridge is writing there"):
        claim_output(out, out / "bridge.csv")
    assert (out / "bridge.csv").read_text() == "time\n0.0\n"  # untouched
    lock.close()
    lock2, _ = claim_output(out, out / "bridge.csv")  # free again once the first one is done
    lock2.close()


def test_the_master_closes_the_plant_first():
    """On a rig the plant is the hardware: it must go to 0 V before the controller FMU is unloaded."""
    from cosim.master import Master, Unit

    closed = []

    class Rec(Unit):
        def __init__(self, name):
            self.name = name
            self.in_values = np.zeros(0)
            self.out_values = np.zeros(1)

        def check_input(self, var):
            pass

        def check_output(self, var):
            pass

        def check_parameter(self, var, value, origin):
            return value

        def bind(self, inputs, outputs):
            self.in_values, self.out_values = np.zeros(len(inputs)), np.zeros(len(outputs))

        def setup(self, start, stop, parameters):
            pass

        def write_inputs(self):
            pass

        def step(self, t, h):
            pass

        def read_outputs(self):
            return self.out_values

        def close(self):
            closed.append(self.name)

    m = Master({"controller": Rec("controller"), "plant": Rec("plant")},
               connections=[("controller.u", "plant.u"), ("plant.y", "controller.y")], step=0.002,
               sequence=["controller", "plant"])
    m.run(0.01)
    assert closed == ["plant", "controller"]


def test_bad_controller_parameters_stop_the_bridge_before_the_rig(controller_fmu, tmp_path, capsys):
    """m = 100000 ran out of memory after ENABLE; now it is bad input, found before the rig is opened
    (nothing listens on the port: any attempt to reach the rig would be a hardware fault, exit 4)."""
    argv = ["bridge", "--hardware", "udp://127.0.0.1:9", "--fmu", str(controller_fmu), "--out", str(tmp_path / "o"),
            "--set", "controller.m=100000"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "m" in err and "controller" in err and err.count("\n") == 1, err
    assert not (tmp_path / "o" / "bridge.csv").exists()


@pytest.mark.parametrize(("setting", "needles"), [
    ("u_max=25", ("controller.u_max = 25", "[0, 24]")),
    ("u_max=nan", ("controller.u_max = nan", "[0, 24]")),
    ("max_bad_samples=0", ("controller.max_bad_samples = 0", "[1, 1e+06]")),
])
def test_out_of_range_controller_parameters_are_bad_input_before_the_rig(native_fmu, tmp_path, capsys, monkeypatch,
                                                                         setting, needles):
    """A value beyond the range the native controller FMU declares (and checks at initialization, which
    made it a controller failure, exit 1, after the rig was enabled) is bad input: exit 2, one line naming
    the parameter, its value and its range, and the rig never hears a datagram."""
    import os

    monkeypatch.setattr(os, "_exit", lambda code: pytest.fail(f"the bridge ran and ended with exit {code}"))
    rig = FakeRig()
    try:
        rc, _, err = run_cli(capsys, "bridge", "--hardware", f"udp://127.0.0.1:{rig.port}", "--fmu", native_fmu,
                             "--duration", "0.1", "--out", tmp_path / "o", "--set", f"controller.{setting}")
        assert_one_line_error(rc, err, f"--set controller.{setting}", *needles)
        assert rig.received == []
        assert not (tmp_path / "o" / "bridge.csv").exists()
    finally:
        rig.close()


def test_emulator_refuses_what_it_cannot_serve(controller_fmu, plant_fmu, tmp_path, capsys):
    plant = plant_fmu
    base = ["emulate", "--listen", "udp://127.0.0.1:0", "--duration", "0.1"]
    cases = [
        ([*base, "--fmu", str(plant), "--set", "theta0=1e20"], "do not fit the rig's 32-bit encoder counts"),
        ([*base, "--fmu", str(plant), "--set", "alpha0=1e308"], "do not fit"),
        ([*base, "--fmu", str(plant), "--set", "alpha0=nan"], "alpha0"),
        ([*base, "--fmu", str(plant), "--set", "Beq=-1"], "Beq"),
        ([*base, "--fmu", str(plant), "--rig", "qube-servo2", "--v-max", "12"], "amplifier limit of 10 V"),
        ([*base, "--fmu", str(controller_fmu)], "not a pendulum plant FMU"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, (argv, err)


def test_the_native_controller_follows_the_rig(tmp_path):
    """On a QUBE the bridge sets the controller's preset to qube-servo2: a structural value of the native
    FMU, so the bridge takes the variant built for it (the shipped build is the SRV02's)."""
    from fmpy import read_model_description

    from cosim.bridge.bridge import default_controller

    path = default_controller("native", [], tmp_path, preset="qube-servo2")
    assert path.parent.name == "variants"
    starts = {v.name: v.start for v in read_model_description(str(path)).modelVariables}
    assert starts["preset"] == "qube-servo2"
    assert default_controller("native", [], tmp_path, preset="qube-servo2") == path  # cached


def test_the_bridge_runs_the_shipped_scenario_with_the_rig_as_its_plant():
    """The bridge's loop is cosim/scenarios/bridge.toml: the wiring of the other scenarios, plus the
    controller's mode for the supervisor's pendulum limit; the rig takes no logging inputs."""
    from cosim import scenario as scenario_mod
    from cosim.bridge.bridge import SCENARIO, bridge_scenario

    scn = bridge_scenario(2.5, 0.002, ["controller.m=12"], "qube-servo2", theta_ref=0.1)
    assert scn.source == SCENARIO and scn.duration == 2.5 and scn.instances["plant"].fmu == "hardware"
    params = scn.instances["controller"].parameters
    assert params["preset"].value == "qube-servo2" and params["m"].value == 12
    assert scn.signals["theta_ref"].fields["value"] == 0.1
    paper = scenario_mod.load("paper")
    assert set(scn.connections) - set(paper.connections) == {("controller.mode", "plant.mode")}
    assert set(paper.connections) - set(scn.connections) == set()
    assert all(paper.record[c] == ref for c, ref in scn.record.items())
    hw = HardwareUnit(FakeBackend(), SafetyLimits())
    with pytest.raises(UserError, match="the rig has no input 'qp_status'"):
        hw.check_input("qp_status")
