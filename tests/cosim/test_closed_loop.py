"""cosim.closed_loop: one loop for any controller block, its inputs and its argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.closed_loop import COLUMNS, HANGING, ihmpc_controller, simulate
from cosim.signals import square_wave
from ihmpc_fmu import LQRBalance
from ihmpc_fmu.ihmpc import SOLVED
from ihmpc_fmu.outputs import BALANCE, QP_NOT_RUN, SWING_UP, ControllerOutput
from plant_fmu import PendulumParameters
from plant_fmu.model import PendulumSimulator

P = PendulumParameters.preset()
UPRIGHT = (0.0, math.radians(3.0), 0.0, 0.0)


class Recorder:
    """A controller block that applies a fixed voltage sequence and records what it was given."""

    dt = 0.002

    def __init__(self, voltages):
        self.voltages, self.seen, self.resets = list(voltages), [], 0

    def reset(self):
        self.resets += 1
        self.seen.clear()

    def step(self, theta, alpha, theta_ref):
        self.seen.append((theta, alpha, theta_ref))
        return ControllerOutput(Vm=self.voltages[len(self.seen) - 1], mode=BALANCE)


def test_the_loop_is_gauss_seidel_against_the_plant():
    """Sample k: the measurement after k steps goes to the block, its voltage is held for step k."""
    volts = np.sin(np.arange(50) / 5.0)
    ctrl = Recorder(volts)
    r = simulate(P, 0.1, controller=ctrl, x0=UPRIGHT, theta_ref=square_wave(0.5, 0.04), tau_d=1e-3)
    assert ctrl.resets == 1 and len(ctrl.seen) == 50 and set(r) == set(COLUMNS)
    sim = PendulumSimulator(P, x0=UPRIGHT, dt=0.002)
    y = sim.measure()
    for k, v in enumerate(volts):
        assert ctrl.seen[k][:2] == tuple(y) and r["theta_true"][k] == sim.x[0]
        y = sim.step(v, 1e-3)
    np.testing.assert_array_equal(r["time"], np.arange(50) * 0.002)
    np.testing.assert_array_equal(r["Vm"], volts)
    np.testing.assert_array_equal(r["du"], np.diff(volts, prepend=0.0))
    assert [s[2] for s in ctrl.seen[:20]] == [0.5] * 10 + [-0.5] * 10  # the square wave, sample by sample
    assert np.all(r["tau_d"] == 1e-3) and np.all(r["mode"] == BALANCE)


@pytest.mark.parametrize("delay", [1, 3])
def test_a_delay_shifts_the_voltage_the_plant_gets(delay):
    """delay = n: the plant gets the voltage of n samples before (0 V before the first arrives)."""
    volts = np.sin(np.arange(50) / 5.0)
    late = simulate(P, 0.1, controller=Recorder(volts), x0=UPRIGHT, delay=delay)
    shifted = simulate(P, 0.1, controller=Recorder(np.concatenate([np.zeros(delay), volts[:-delay]])), x0=UPRIGHT)
    np.testing.assert_array_equal(late["theta_true"], shifted["theta_true"])
    np.testing.assert_array_equal(late["alpha_true"], shifted["alpha_true"])
    np.testing.assert_array_equal(late["Vm"], volts)  # the controller's output, as it left


def test_stop_angle_ends_the_run_after_the_fall():
    r = simulate(P, 5.0, controller=Recorder([0.0] * 2500), x0=UPRIGHT, stop_angle=math.radians(45.0))
    n = len(r["time"])
    assert 100 < n < 2500 and all(len(v) == n for v in r.values())
    assert abs(r["alpha_true"][-1]) <= math.radians(45.0)  # the last sample recorded is before the fall


def test_default_block_is_the_ihmpc_in_the_mode_its_start_asks_for():
    assert ihmpc_controller(P, UPRIGHT).supervisor.mode == BALANCE
    assert ihmpc_controller(P, HANGING).supervisor.mode == SWING_UP
    assert ihmpc_controller(P, (0.0, 2 * math.pi + 0.1, 0.0, 0.0)).supervisor.mode == BALANCE
    lqr, ihmpc = (simulate(P, 1.0, x0=UPRIGHT, controller=c) for c in (LQRBalance(P), None))
    assert np.all(ihmpc["qp_status"] == SOLVED) and np.all(lqr["qp_status"] == QP_NOT_RUN)  # one output, both blocks
    assert np.max(np.abs(lqr["alpha_true"][-50:])) < math.radians(1.0) > np.max(np.abs(ihmpc["alpha_true"][-50:]))


def test_a_signal_is_a_function_of_one_time():
    s = square_wave(2.0, 1.0, start=0.5, stop=2.0, offset=1.0)
    assert [s(t) for t in (0.0, 0.5, 0.99, 1.0, 1.499, 1.5, 2.0)] == [1.0, 3.0, 3.0, -1.0, -1.0, 3.0, 1.0]
    t = np.linspace(0.0, 3.0, 301)
    np.testing.assert_array_equal(s.evaluate(t), [s(x) for x in t])


class NoDt:
    def reset(self):
        pass

    def step(self, theta, alpha, theta_ref):
        return ControllerOutput()


class ReturnsFloat(Recorder):
    def step(self, theta, alpha, theta_ref):
        return 0.0


@pytest.mark.parametrize("kwargs, error, needle", [
    (dict(duration=math.inf), ValueError, "duration = inf must be a finite number of seconds"),
    (dict(duration=0.001), ValueError, r"duration = 0.001 s must be at least one sample \(0.002 s\)"),
    (dict(x0=(0.0, math.nan, 0.0, 0.0)), ValueError, "x0 = .* must be 4 finite numbers"),
    (dict(x0=(0.0, 0.1)), ValueError, "x0 = .* must be 4 finite numbers"),
    (dict(theta_ref=math.nan), ValueError, "theta_ref = nan must be a finite number, a Signal or a function"),
    (dict(tau_d="0.1"), ValueError, "tau_d = '0.1' must be"),
    (dict(delay=-1), ValueError, "delay = -1 must be a whole number of samples >= 0"),
    (dict(delay=1.5), ValueError, "delay = 1.5 must be a whole number of samples >= 0"),
    (dict(stop_angle=4.0), ValueError, r"stop_angle = 4.0 rad must be in \(0, pi\)"),
    (dict(controller=object()), TypeError, r"controller must have .dt, .reset\(\) and .step"),
    (dict(controller=NoDt()), ValueError, "controller.dt = None must be its sample time"),
    (dict(controller=ReturnsFloat([])), TypeError, "ReturnsFloat.step returned float, expected an "
                                                   "ihmpc_fmu.outputs.ControllerOutput"),
    (dict(plant_params={}), TypeError, "plant_params must be a PendulumParameters, got dict"),
])
def test_bad_arguments_name_the_cause(kwargs, error, needle):
    args = dict(plant_params=P, duration=0.1, controller=Recorder([0.0] * 50), x0=UPRIGHT) | kwargs
    with pytest.raises(error, match=needle):
        simulate(args.pop("plant_params"), args.pop("duration"), **args)
