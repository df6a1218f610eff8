"""The stock LQR balance controller baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ihmpc_fmu import LQRBalance
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch, PendulumSimulator

P = PendulumParameters.preset("srv02-rotpen")


def run(ctrl, x0, ref, n, mismatch=None):
    sim = PendulumSimulator(P, x0=x0, dt=ctrl.dt, mismatch=mismatch)
    y = sim.measure()
    xs, us = [], []
    for k in range(n):
        u = ctrl.step(y[0], y[1], ref(k * ctrl.dt))
        y = sim.step(u)
        xs.append(sim.x.copy())
        us.append(u)
    return np.array(xs), np.array(us)


def test_lqr_gain_is_stabilizing():
    c = LQRBalance(P, 0.002)
    assert c.K.shape == (1, 4)
    assert np.max(np.abs(np.linalg.eigvals(c.Ad - c.Bd @ c.K))) < 1.0


@pytest.mark.parametrize("mismatch", [None, Mismatch.rig_like(P).replace(tau_coulomb=5e-3, V_deadzone=0.1,
                                                                           scales={"Beq": 1.5})],
                         ids=["nominal", "mismatch"])
def test_lqr_balances_nonlinear_plant_from_3_deg(mismatch):
    c = LQRBalance(P, 0.002)
    xs, us = run(c, [0.0, math.radians(3.0), 0.0, 0.0], lambda t: 0.0, 5000, mismatch)
    assert np.max(np.abs(xs[:, 1])) < math.radians(6.0)
    assert np.max(np.abs(xs[-500:, 1])) < math.radians(0.5)
    assert np.max(np.abs(xs[-500:, 0])) < math.radians(5.0)
    assert np.max(np.abs(us)) <= P.v_max


def test_lqr_follows_arm_reference_and_saturates():
    c = LQRBalance(P, 0.002, v_max=5.0)
    xs, us = run(c, [0.0, math.radians(3.0), 0.0, 0.0], lambda t: math.radians(10.0) if t > 1 else 0.0, 4000)
    assert abs(xs[-1, 0] - math.radians(10.0)) < math.radians(0.5)
    assert np.max(np.abs(us)) <= 5.0


def test_lqr_validation_and_reset():
    with pytest.raises(ValueError, match="dt"):
        LQRBalance(P, 0.0)
    with pytest.raises(ValueError, match="Q"):
        LQRBalance(P, 0.002, Q=(1.0, -1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="R"):
        LQRBalance(P, 0.002, R=0.0)
    c = LQRBalance(P, 0.002)
    c.step(0.0, 0.01)
    c.step(0.0, 0.02)
    c.reset()
    assert c.step(0.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="non-finite"):
        c.step(float("nan"), 0.0)
