"""The LQ-MPC + Kalman baseline (the practitioner's peer): its QP, filter, limits and failure policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.closed_loop import simulate
from ihmpc_fmu.ihmpc import FALLBACK
from ihmpc_fmu.lqmpc import LQMPCBalance
from ihmpc_fmu.outputs import BALANCE, QP_NOT_RUN, ControllerOutput
from plant_fmu import PendulumParameters

P = PendulumParameters.preset("srv02-rotpen")
X0 = (0.0, 0.05, 0.0, 0.0)


@pytest.fixture(scope="module")
def lq():
    return LQMPCBalance(P)


def test_terminal_cost_and_kalman_gain_are_the_dares(lq):
    A, B, Q, R, Pt = lq.Ae, lq.Be, lq.Q, lq.R, lq.P
    riccati = A.T @ Pt @ A - A.T @ Pt @ B @ np.linalg.solve(R + B.T @ Pt @ B, B.T @ Pt @ A) + Q - Pt
    assert np.max(np.abs(riccati)) < 1e-8 * np.max(np.abs(Pt))
    Ad, C, S = lq.Ad, lq.C, lq.S
    filt = Ad @ S @ Ad.T - Ad @ S @ C.T @ np.linalg.solve(C @ S @ C.T + lq.Rk, C @ S @ Ad.T) + lq.Qk - S
    assert np.max(np.abs(filt)) < 1e-8 * np.max(np.abs(S))
    np.testing.assert_allclose(lq.L, S @ C.T @ np.linalg.inv(C @ S @ C.T + lq.Rk), rtol=1e-10)
    assert np.max(np.abs(np.linalg.eigvals(Ad - Ad @ lq.L @ C))) < 1.0  # the filter converges


def test_unconstrained_first_move_is_the_infinite_horizon_lqr(lq):
    """With the Riccati terminal cost and no active row, the first move is -K xi (K the DARE's LQR gain)."""
    K = np.linalg.solve(lq.R + lq.Be.T @ lq.P @ lq.Be, lq.Be.T @ lq.P @ lq.Ae)
    xi = np.array([0.01, 0.002, 0.0, 0.0, 0.1])
    dv, cost, status, _ = lq.moves(xi)
    assert status == 0 and abs(dv[0]) < lq.du_max
    assert dv[0] == pytest.approx(-(K @ xi)[0], rel=1e-6)
    assert cost == pytest.approx(xi @ lq.P @ xi - xi @ lq.Q @ xi, rel=1e-6)  # the LQR's value less the stage-0 term


def test_balances_from_0_05_rad_with_its_limits_held_every_sample():
    """A 20 deg arm step with |du| <= 0.3 V and |u| <= 3 V: both limits bind, neither is exceeded."""
    c = LQMPCBalance(P, du_max=0.3, u_max=3.0)
    r = simulate(P, 6.0, controller=c, x0=X0, theta_ref=lambda t: math.radians(20.0) if t >= 1.0 else 0.0)
    assert len(r["time"]) == 3000 and np.all(r["mode"] == BALANCE) and np.all(r["qp_status"] == 0)
    assert np.max(np.abs(r["du"][1:])) <= 0.3 + 1e-9 and np.max(np.abs(r["du"][1:])) > 0.3 - 1e-6
    assert np.max(np.abs(r["Vm"])) <= 3.0 + 1e-9 and np.max(np.abs(r["Vm"])) > 3.0 - 1e-6
    assert np.max(np.abs(r["alpha_true"][r["time"] >= 0.5])) < math.radians(5.0)
    assert abs(r["theta_true"][-1] - math.radians(20.0)) < math.radians(1.0)  # no integral action: near, not on


def test_non_finite_input_holds_the_input_and_a_failed_qp_walks_back():
    c = LQMPCBalance(P)
    c.step(0.0, 0.05, 0.0)
    held = c.u
    out = c.step(math.nan, 0.05, 0.0)
    assert isinstance(out, ControllerOutput) and out.Vm == held and out.qp_status == QP_NOT_RUN
    assert "non-finite" in out.fault and out.slacks() == (0.0,) * 5
    c.hand_over([0.0, 0.0, 0.0, 0.0], 14.0)  # outside |u| <= 12 V by more than du_max: no feasible move
    out = c.step(0.0, 0.0, 0.0)
    assert out.qp_status & FALLBACK and out.Vm == pytest.approx(13.0)  # one du_max back towards the box
    c.reset()
    assert c.u == 0.0 and c.z is None


@pytest.mark.parametrize("kwargs, named", [
    ({"dt": 0.0}, "dt"), ({"horizon": 0}, "horizon"), ({"horizon": 2.5}, "horizon"), ({"Qy": (1.0, -1.0)}, "Qy"),
    ({"Qy": (1.0, 2.0, 3.0)}, "Qy"), ({"R": 0.0}, "R"), ({"du_max": -1.0}, "du_max"), ({"u_max": math.nan}, "u_max"),
    ({"Qk": np.ones((3, 3))}, "Qk"), ({"Rk": (0.0, 1e-6)}, "Rk"),
])
def test_argument_errors_name_the_argument(kwargs, named):
    with pytest.raises(ValueError, match=rf"^{named}\b"):
        LQMPCBalance(P, **kwargs)
