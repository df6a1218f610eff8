"""Big moves, arm travel and the tuning per rig (docs/studies/moves.md, benchmarks/study_moves.py): the
targets on the nonlinear plant with full mismatch, shortened to the first complete levels."""

import math

import numpy as np
import pytest

from cosim.closed_loop import simulate
from cosim.metrics import level_end_errors
from cosim.signals import square_wave
from ihmpc_fmu import Tuning
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE, SETPOINT_CLAMPED
from ihmpc_fmu.reference import JUMP, MoveShaper
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

P = PendulumParameters.preset("srv02-rotpen")
QUBE = PendulumParameters.preset("qube-servo2")
FULL = Mismatch.rig_like(P).replace(tau_coulomb=5e-3, V_deadzone=0.1, scales={"Beq": 1.5})
DEG = math.pi / 180.0


def square(params, tuning, amplitude, duration, mismatch):
    """(IAE deg s, arm error at each completed level's end deg, the run) of a square wave of period 5 s from 1 s."""
    ctrl = PendulumController(params, tuning, start_mode=BALANCE)
    r = simulate(params, duration, controller=ctrl, x0=(0.0, 0.05, 0.0, 0.0), mismatch=mismatch,
                 theta_ref=square_wave(amplitude * DEG, 5.0, start=1.0), stop_angle=45 * DEG)
    assert len(r["time"]) == round(duration / 0.002), "the pendulum fell"
    ends = level_end_errors(r["time"], r["theta_true"], r["theta_ref"], start=1.0)[:-1]
    return np.degrees(np.sum(np.abs(r["theta_true"] - r["theta_ref"])) * 0.002), np.degrees(ends), r


#: the LQ-MPC + Kalman filter (balance_law "lqmpc", same limits) on the same runs, 8.6 s, noise seed 0: IAE deg s
LQMPC_IAE = {45: 279.0, 60: 370.0}


@pytest.mark.parametrize("amplitude", [45, 60])
def test_large_square_waves_reach_every_level_and_beat_the_lq_mpc(amplitude):
    """+-45 and +-60 deg, 2.5 s levels: the arm within 1 deg at every level's end (measured 0.05-0.16 deg;
    before: up to 46 and 75 deg short), IAE below the LQ-MPC's (measured 253 and 339 deg s)."""
    iae, ends, _ = square(P, Tuning.preset("srv02-rotpen"), amplitude, 8.6, FULL)
    assert len(ends) == 3 and np.max(ends) <= 1.0
    assert iae <= LQMPC_IAE[amplitude]


@pytest.mark.parametrize("size, bound", [(0.5, 65.0), (0.8, 90.0)])
def test_a_torque_pulse_keeps_the_arm_near_its_travel_limit(size, bound):
    """theta_max = 60 deg, a 20 ms pulse on the pendulum balancing at 0: recovered, |theta| <= 65 / 90 deg
    (measured 42 / 74 deg; without the limit 60 / 97 deg)."""
    ctrl = PendulumController(P, Tuning.preset("srv02-rotpen").replace(theta_max=60 * DEG), start_mode=BALANCE)
    r = simulate(P, 4.0, controller=ctrl, x0=(0.0, 0.0, 0.0, 0.0), mismatch=FULL, stop_angle=45 * DEG,
                 tau_d=lambda t: size if 1.0 <= t < 1.02 - 1e-9 else 0.0)
    assert len(r["time"]) == 2000, "the pendulum fell"
    assert np.degrees(np.max(np.abs(r["theta_true"]))) <= bound
    assert abs(r["theta_true"][-1]) < 2 * DEG  # and back on its set point


def test_a_set_point_beyond_the_travel_is_clamped_and_said_so():
    ctrl = PendulumController(P, Tuning(theta_max=30 * DEG, move_time=0.0), start_mode=BALANCE)
    inside = ctrl.step(0.0, 0.0, 20 * DEG)
    beyond = ctrl.step(0.0, 0.0, -80 * DEG)
    assert inside.fault == "" and beyond.fault == SETPOINT_CLAMPED and "clamped" in beyond.fault
    # the QP was given -30 deg: delta_y(theta) = x_s(k+m) - y_sp, about +30 deg from an arm at 0
    assert beyond.delta_y[0] == pytest.approx(30 * DEG, abs=2 * DEG)


def test_the_qube_does_not_chatter_and_beats_the_lq_mpc_on_the_arm():
    """QUBE-Servo 2 rig-like (2048 counts, 2e-3 N.m Coulomb, 0.05 V dead zone), +-20 deg wave, 8.6 s: |du| at
    its limit in <= 1 % of the samples after 5 s (measured 0 %; R = 1: 28 %); the arm error at each level's
    end within the LQ-MPC's (its worst 2.49 deg; measured 0.07-0.26).  The Vm std after 5 s is 0.54 V
    (R = 10: 0.63 V, R = 1: 0.93 V), not the 0.3 V aimed at: the stick-slip of the Coulomb friction,
    docs/studies/robust.md."""
    mismatch = Mismatch.rig_like(QUBE).replace(tau_coulomb=2e-3, V_deadzone=0.05)
    t = Tuning.preset("qube-servo2")
    assert t.u_max[0] == 10.0 and PendulumController(QUBE).tuning.u_max[0] == 10.0
    _, ends, r = square(QUBE, t, 20, 8.6, mismatch)
    w = r["time"] >= 5.0
    assert np.mean(np.abs(r["du"][w]) >= 0.999) <= 0.01
    assert np.max(ends) <= 2.49
    assert np.std(r["Vm"][w]) < 0.6


def test_presets_default_to_the_rigs_amplifier_and_travel():
    srv, qube = Tuning.preset("srv02-rotpen"), Tuning.preset("qube-servo2")
    assert (srv.u_min[0], srv.u_max[0], srv.theta_max) == (-12.0, 12.0, pytest.approx(90 * DEG))
    assert (qube.u_min[0], qube.u_max[0], qube.theta_max, qube.R[0, 0]) == (-10.0, 10.0, math.inf, 40.0)
    assert PendulumController(P).tuning.theta_max == srv.theta_max
    assert PendulumController(P.replace(name="custom")).tuning.theta_max == math.inf  # Tuning()
    with pytest.raises(ValueError, match="unknown preset 'qube'"):
        Tuning.preset("qube")


@pytest.mark.parametrize("changes, message", [
    (dict(theta_max=-1.0), "'theta_max' must be > 0"), (dict(theta_max=math.nan), "'theta_max' must be > 0"),
    (dict(S_theta=math.inf), "'S_theta' must be > 0 and finite"), (dict(move_time=-1.0), "'move_time'"),
    (dict(move_acc=(2.0, 1.0)), "'move_acc' must be"), (dict(move_rate=0.0), "'move_rate'")])
def test_bad_travel_and_move_fields_are_refused_naming_them(changes, message):
    with pytest.raises(ValueError, match=message):
        Tuning(**changes)


def test_a_step_becomes_a_move_of_the_planned_time_and_ends_on_the_set_point():
    dt, mt = 0.002, 1.6
    s = MoveShaper(dt, mt, 0.5, 6.0, 4.0)
    assert s.step(0.0) == 0.0
    refs = np.array([s.step(1.0) for _ in range(1000)])  # 1 rad: a = 4 / 1.6^2 = 1.56 rad/s^2
    arrive = np.argmax(refs == 1.0) * dt
    assert mt - 0.05 <= arrive <= mt + 0.05 and np.all(np.diff(refs) >= 0) and refs[-1] == 1.0
    big = MoveShaper(dt, mt, 0.5, 6.0, 4.0)
    big.step(0.0)
    refs = np.array([big.step(3.0) for _ in range(2000)])
    v = np.diff(refs) / dt
    moving = v[:np.argmax(refs == 3.0) - 1]  # the last sample snaps onto the set point
    assert np.max(v) <= 4.0 + 1e-9 and np.max(np.abs(np.diff(moving))) <= 6.0 * dt + 1e-9  # rate, acceleration
    slow = MoveShaper(dt, mt, 0.5, 6.0, 4.0)
    slow.step(0.0)
    assert slow.step(0.5 * JUMP) == 0.5 * JUMP  # a slow change from rest passes
    assert MoveShaper(dt, 0.0, 0.5, 6.0, 4.0).step(2.0) == 2.0
