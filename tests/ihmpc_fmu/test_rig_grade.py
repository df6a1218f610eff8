"""The rig-grade targets for Tuning(): the arm reaches each level under friction and a dead
zone, and the voltage does not chatter in balance (docs/studies/rig_grade.md)."""

import math

import numpy as np
import pytest
import scipy.linalg

from cosim.closed_loop import simulate
from cosim.metrics import level_end_errors
from cosim.signals import square_wave
from ihmpc_fmu import Tuning
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.estimator import KalmanFilter
from ihmpc_fmu.opom import OPOM
from ihmpc_fmu.outputs import BALANCE
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

P = PendulumParameters.preset("srv02-rotpen")
FULL = Mismatch.rig_like(P).replace(tau_coulomb=5e-3, V_deadzone=0.1, scales={"Beq": 1.5})


def issue_test(tuning, mismatch):
    """The issue's test: alpha0 = 0.05 rad, +-20 deg square wave of period 5 s from 1 s, 20 s;
    (max |alpha| after 1 s in deg, theta IAE in deg s, arm error at each completed level's end in deg)."""
    ctrl = PendulumController(P, tuning, start_mode=BALANCE)
    r = simulate(P, 20.0, controller=ctrl, x0=(0.0, 0.05, 0.0, 0.0), mismatch=mismatch,
                 theta_ref=square_wave(math.radians(20.0), 5.0, start=1.0), stop_angle=math.radians(45.0))
    t = r["time"]
    assert len(t) == 10000, "the pendulum fell"
    ends = level_end_errors(t, r["theta_true"], r["theta_ref"], start=1.0)[:-1]
    iae = np.sum(np.abs(r["theta_true"] - r["theta_ref"])) * ctrl.dt
    return np.degrees(np.max(np.abs(r["alpha_true"][t >= 1.0]))), math.degrees(iae), np.degrees(ends)


def test_paper_tuning_keeps_the_chapters_filter_and_move_weight():
    t = Tuning.paper()
    assert t.R[0, 0] == 0.098 and np.all(t.Qd == 0.0) and np.array_equal(t.Qk, np.eye(9))
    d = Tuning()
    assert d.R[0, 0] == 4.0 and d.Qd[0, 0] == 1e4 and d.m == 20  # R = 1 at m = 9 (docs/studies/moves.md)


@pytest.mark.parametrize("bad", [-1.0, [[1.0, 2.0], [2.0, 1.0]], math.nan])
def test_input_noise_must_be_positive_semidefinite(bad):
    with pytest.raises(ValueError, match="Qd"):
        Tuning(Qd=bad)


def test_input_noise_enters_the_filter_through_B():
    model = OPOM.from_parameters(P, 0.002)
    t = Tuning()
    kf = KalmanFilter(model, t.Qk, t.Rk, Qd=t.Qd)
    Pm = scipy.linalg.solve_discrete_are(model.A.T, model.C.T, t.Qk + 1e4 * model.B @ model.B.T, t.Rk)
    K = Pm @ model.C.T @ np.linalg.inv(model.C @ Pm @ model.C.T + t.Rk)
    np.testing.assert_allclose(kf.gain, K, rtol=1e-6, atol=1e-9)
    plain = KalmanFilter(model, t.Qk, t.Rk)
    assert np.all(plain.Qd == 0.0) and not np.allclose(plain.gain, kf.gain)


def test_full_mismatch_arm_reaches_each_level_better_than_the_lq_mpc_peer():
    alpha_max, iae, ends = issue_test(Tuning(), FULL)
    # the issue's LQ-MPC + KF: 1.95 deg, 358 deg s, 0.3-0.8 deg; Tuning() before: 3.40, 464, 1.23-6.28
    assert alpha_max < 1.95 and iae < 358.0
    assert np.max(ends) < 0.3
    _, _, ends_before = issue_test(Tuning(m=9, R=0.098, Qd=0.0, move_time=0.0), FULL)
    assert np.max(ends_before) > 1.0  # the creep this tuning fixes


def test_nominal_is_no_worse_than_before():
    alpha_max, iae, ends = issue_test(Tuning(), None)
    assert alpha_max <= 1.71 and np.max(ends) <= 0.024 and iae < 335.0


def test_balance_on_rig_like_measurements_does_not_chatter():
    ctrl = PendulumController(P, Tuning(), start_mode=BALANCE)
    r = simulate(P, 10.0, controller=ctrl, x0=(0.0, 0.05, 0.0, 0.0), mismatch=Mismatch.rig_like(P, noise_seed=1))
    w = r["time"] >= 5.0
    assert np.std(r["Vm"][w]) < 0.3  # 0.75 V with R = 0.098
    assert np.mean(np.abs(r["du"][w]) >= 0.999) <= 0.01  # 15 % with R = 0.098
    assert np.degrees(np.max(np.abs(r["alpha_true"][w]))) < 0.5
