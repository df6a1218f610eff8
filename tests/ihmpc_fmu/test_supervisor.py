import math

import numpy as np
import pytest

from ihmpc_fmu.outputs import BALANCE, FAULT, SWING_UP
from ihmpc_fmu.supervisor import (
    EnergyTarget,
    Supervisor,
    SwingUpSettings,
    VelocityEstimator,
    pendulum_energy,
    swing_up_voltage,
    voltage_for_arm_acceleration,
    wrap_angle,
)
from plant_fmu import PendulumParameters
from plant_fmu.model import derivatives

P = PendulumParameters.preset()


def test_energy_is_zero_upright_and_minus_2d_hanging():
    assert pendulum_energy(0.0, 0.0, P) == 0.0
    assert pendulum_energy(math.pi, 0.0, P) == pytest.approx(-2 * P.d)
    assert pendulum_energy(3 * math.pi, 0.0, P) == pytest.approx(-2 * P.d)


def test_voltage_for_arm_acceleration_inverts_eq1():
    rng = np.random.default_rng(0)
    for _ in range(100):
        x = rng.uniform([-1, -4, -5, -10], [1, 4, 5, 10])
        acc = rng.uniform(-50, 50)
        V = voltage_for_arm_acceleration(acc, x[1], x[2], x[3], P)
        assert derivatives(x, V, P)[2] == pytest.approx(acc, rel=1e-9, abs=1e-9)


def test_swing_up_pumps_energy_into_a_hanging_pendulum():
    s = SwingUpSettings.preset()
    assert swing_up_voltage(0.0, math.pi, 0.0, 0.0, P, s) > 0  # sign(0) = +1 kicks it
    # moving: dE/dt = b cos(alpha) alpha_dot theta_ddot must be positive while E < E_ref
    x = np.array([0.0, math.pi - 0.3, 0.0, 2.0])
    V = swing_up_voltage(x[0], x[1], x[2], x[3], P, s)
    thdd = derivatives(x, V, P)[2]
    assert P.b * math.cos(x[1]) * x[3] * thdd > 0


def test_wrap_angle():
    assert wrap_angle(2 * math.pi + 0.1) == pytest.approx(0.1)
    assert wrap_angle(-2 * math.pi - 0.1) == pytest.approx(-0.1)
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)


def test_velocity_estimator_tracks_a_ramp():
    v = VelocityEstimator(0.002, 2 * math.pi * 25)
    for k in range(500):
        rate = v.update(3.0 * k * 0.002)
    assert rate == pytest.approx(3.0, rel=1e-6)


def test_supervisor_catches_falls_and_faults():
    s = SwingUpSettings(catch_angle=0.3, fall_angle=0.8, catch_rate=5.0, max_bad_samples=2)
    sup = Supervisor(s)
    assert sup.next_mode(0.5, 0.0, True) == SWING_UP
    assert sup.next_mode(0.2, 6.0, True) == SWING_UP  # too fast to catch
    assert sup.next_mode(0.2, 1.0, True) == BALANCE
    assert sup.next_mode(0.7, 1.0, True) == BALANCE  # within the fall angle
    assert sup.next_mode(0.9, 1.0, True) == SWING_UP
    assert (sup.catches, sup.falls) == (1, 1)
    assert [sup.next_mode(math.nan, math.nan, False) for _ in range(3)] == [SWING_UP, SWING_UP, FAULT]
    assert sup.next_mode(0.0, 0.0, True) == FAULT  # latched
    sup.reset()
    assert sup.mode == SWING_UP


@pytest.mark.parametrize(
    "kwargs, name",
    [({"mu": -1.0}, "'mu'"), ({"acc_max": math.nan}, "'acc_max'"), ({"k_theta": -1.0}, "'k_theta'"),
     ({"catch_angle": 0.5, "fall_angle": 0.4}, "'fall_angle'"), ({"catch_angle": 2.0, "fall_angle": 3.0},
                                                                   "'catch_angle'"),
     ({"max_bad_samples": -1}, "'max_bad_samples'"), ({"E_raise_max": -0.1}, "'E_raise_max'"),
     ({"E_raise_max": math.inf}, "'E_raise_max'")],
)
def test_bad_settings_name_the_field(kwargs, name):
    with pytest.raises(ValueError, match=name):
        SwingUpSettings(**kwargs)


def test_unknown_preset_and_start_mode():
    with pytest.raises(ValueError, match="unknown preset"):
        SwingUpSettings.preset("segway")
    with pytest.raises(ValueError, match="start_mode"):
        Supervisor(SwingUpSettings(), start_mode=FAULT)


def _turn(e, deg):
    """A passage through the lower half that turns at ``deg`` from upright; the target after it."""
    e.update(math.radians(120.0), 3.0, P)
    e.update(math.radians(deg), 0.2, P)
    return e.update(math.radians(deg), -0.1, P)


def deficit(deg):
    return P.d * (1 - math.cos(math.radians(deg)))


def test_energy_target_rises_after_a_near_miss_or_a_stall_once_per_passage():
    e = EnergyTarget(SwingUpSettings(E_ref=0.01, E_raise_max=0.15, catch_angle=math.radians(20.0)))
    assert e.update(math.radians(30.0), 1.0, P) == 0.01  # not armed yet: nothing below has passed
    assert e.update(math.radians(30.0), -1.0, P) == 0.01
    assert _turn(e, 80.0) == 0.01  # the pump building up: 80, then 60 deg short
    assert _turn(e, 60.0) == 0.01
    stalled = _turn(e, 58.0)  # hardly closer than the last passage: stalled, raised by its deficit
    assert stalled == pytest.approx(0.01 + deficit(58.0))
    near = _turn(e, 25.0)  # a near miss (within twice the catch angle)
    assert near == pytest.approx(stalled + deficit(25.0))
    assert e.update(math.radians(25.0), 0.1, P) == near  # a noisy rate flips again: once per passage
    assert _turn(e, 38.0) == 0.01 + 0.15  # capped at E_raise_max
    e.reset()
    assert e.update(0.1, 0.0, P) == 0.01
