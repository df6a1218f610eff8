"""Steady-state Kalman filter on the OPOM."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from ihmpc_fmu import OPOM, KalmanFilter, Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import PendulumSimulator

P = PendulumParameters.preset("srv02-rotpen")
DT = 0.002


@pytest.fixture(scope="module")
def model():
    return OPOM.from_parameters(P, DT)


def test_gain_is_the_steady_state_kalman_gain(model):
    kf = KalmanFilter(model, np.eye(9), 2.4e-6 * np.eye(2))
    A, C = model.A, model.C
    Pp = kf.P
    # DARE residual for the a-priori covariance
    S = C @ Pp @ C.T + kf.Rk
    rhs = A @ (Pp - Pp @ C.T @ np.linalg.solve(S, C @ Pp)) @ A.T + kf.Qk
    assert np.max(np.abs(Pp - rhs)) <= 1e-8 * np.max(np.abs(Pp))
    np.testing.assert_allclose(kf.gain, Pp @ C.T @ np.linalg.inv(S), rtol=1e-8, atol=1e-12)
    assert kf.gain.shape == (9, 2)
    # the filter error dynamics (I - K C) A are stable
    assert np.max(np.abs(np.linalg.eigvals((np.eye(9) - kf.gain @ C) @ A))) < 1.0


def minimal_plant():
    """Minimal 4-state linear model of Eq. 2 (ZOH at DT), absolute input Vm."""
    A, B, C, D = P.linearization()
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, C, D), DT, method="zoh")
    return Ad, Bd, Cd


@pytest.mark.parametrize("tuning,tol", [(Tuning.paper(), 3e-6), (Tuning(), 3e-5)], ids=["paper", "default"])
def test_estimate_converges_on_noiseless_minimal_model_output(model, tuning, tol):
    """Feed the filter the exact output of a minimal model that starts away from rest.

    With an arbitrary initial condition and a stabilizing feedback on the minimal model, the
    OPOM-consistent output predicted by the filter must match the measured one, and the
    one-step-ahead prediction error must vanish."""
    Ad, Bd, Cd = minimal_plant()
    K = np.array([[-2.0, 30.0, -2.5, 4.0]])  # a stabilizing state feedback (checked below)
    assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K))) < 1.0
    kf = KalmanFilter(model, tuning.Qk, tuning.Rk)
    xp = np.array([0.05, math.radians(3.0), 0.0, 0.0])
    u_prev = 0.0
    errs = []
    for k in range(4000):
        y = Cd @ xp
        pred = model.C @ kf.x
        errs.append(np.max(np.abs(y - pred)))
        kf.correct(y)
        ref = 0.1 if k > 1000 else 0.0
        u = float(-(K @ (xp - np.array([ref, 0, 0, 0])))[0])
        du = u - u_prev
        kf.predict([du])
        xp = Ad @ xp + Bd[:, 0] * u
        u_prev = u
    errs = np.array(errs)
    assert errs[:5].max() > 1e-3
    assert errs[-500:].max() < tol
    assert errs[-1] < errs[-500]  # still converging (exponentially)


def test_estimate_tracks_nonlinear_plant_small_motion(model):
    kf = KalmanFilter(model)
    sim = PendulumSimulator(P, x0=[0.0, 0.01, 0.0, 0.0], dt=DT)
    y = sim.measure()
    for k in range(200):
        kf.correct(y)
        du = 0.02 if k == 10 else 0.0
        kf.predict([du])
        y = sim.step(0.02 if k >= 10 else 0.0)
    np.testing.assert_allclose(model.C @ kf.x, y, atol=2e-4)


def test_reset_and_validation(model):
    kf = KalmanFilter(model)
    kf.correct([0.1, 0.0])
    assert np.any(kf.x != 0)
    kf.reset()
    np.testing.assert_array_equal(kf.x, 0.0)
    kf.reset(np.ones(9))
    np.testing.assert_array_equal(kf.x, 1.0)
    with pytest.raises(ValueError, match="x0"):
        kf.reset(np.ones(3))
    with pytest.raises(ValueError, match="y"):
        kf.correct([np.nan, 0.0])
    with pytest.raises(ValueError, match="y"):
        kf.correct([0.0])
    with pytest.raises(ValueError, match="du"):
        kf.predict([np.inf])
    with pytest.raises(ValueError, match="Qk"):
        KalmanFilter(model, np.eye(4), np.eye(2))
    with pytest.raises(ValueError, match="Rk"):
        KalmanFilter(model, np.eye(9), -np.eye(2))
    with pytest.raises(ValueError, match="Qk"):
        KalmanFilter(model, np.full((9, 9), np.nan), np.eye(2))


def test_scipy_dare_consistency(model):
    # same covariance as scipy's DARE directly
    Q, R = np.eye(9), 2.4e-6 * np.eye(2)
    Pp = scipy.linalg.solve_discrete_are(model.A.T, model.C.T, Q, R)
    np.testing.assert_allclose(KalmanFilter(model, Q, R).P, 0.5 * (Pp + Pp.T), rtol=1e-10)
