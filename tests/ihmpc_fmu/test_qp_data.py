"""``IHMPC.qp_data``: the QP that ``IHMPC.solve`` solves, handed to any solver, gives the same answer."""

from __future__ import annotations

import math

import daqp
import numpy as np
import piqp
import pytest

from ihmpc_fmu import IHMPC, OPOM, KalmanFilter, Tuning
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.ihmpc import INFEASIBLE, PIQP_SETTINGS
from plant_fmu import PendulumParameters
from plant_fmu.model import PendulumSimulator

P_SRV = PendulumParameters.preset("srv02-rotpen")


def balance_samples(n=1200, seed=3):
    """(x, u_prev, y_sp) of a closed loop near upright with +-20 deg set-point steps, every 8th
    sample: constrained samples (steps, |du| = du_max) and unconstrained ones."""
    t = Tuning()
    model = OPOM.from_parameters(P_SRV, t.dt)
    mpc, kf = IHMPC(model, t), KalmanFilter(model, t.Qk, t.Rk)
    sim = PendulumSimulator(P_SRV, x0=[0.0, math.radians(3.0), 0.0, 0.0], dt=t.dt)
    rng = np.random.default_rng(seed)
    u, y, out = np.zeros(1), sim.measure(), []
    for k in range(n):
        ref = math.radians(20.0) * (1 if k < 600 else -1)
        x, y_sp = kf.correct(y), np.array([ref, 0.0])
        if k % 8 == 0:
            out.append((x.copy(), u.copy(), y_sp))
        sol = mpc.solve(x, u, y_sp)
        u = u + sol.du[0]
        y = sim.step(float(u[0])) + rng.normal(0.0, 1e-5, 2)
        kf.predict(sol.du[0])
    return model, t, out


@pytest.fixture(scope="module")
def samples():
    return balance_samples()


def piqp_solve(qp):
    s = piqp.DenseSolver()
    for k, v in PIQP_SETTINGS.items():
        setattr(s.settings, k, v)
    s.setup(np.asfortranarray(qp.P), qp.q, None if qp.A is None else np.asfortranarray(qp.A), qp.b,
            np.asfortranarray(qp.G), qp.lower, qp.upper)
    assert s.solve() == piqp.PIQP_SOLVED
    return np.array(s.result.x)


def objective(qp, du):
    return 0.5 * du @ qp.P @ du + qp.q @ du + qp.constant


def test_qp_data_shapes_and_units(samples):
    model, t, data = samples
    mpc = IHMPC(model, t)
    qp = mpc.qp_data(*data[0])
    nv, nc = t.m * model.nu, t.m * model.nu + (t.m - 1) * model.nu
    assert qp.P.shape == (nv, nv) and qp.q.shape == (nv,) and qp.G.shape == (nc, nv)
    assert qp.lower.shape == qp.upper.shape == (nc,) and qp.A is None and qp.b is None
    np.testing.assert_array_equal(qp.P, qp.P.T)
    assert np.linalg.eigvalsh(qp.P).min() > 0
    # the first nv rows are the moves' box: |du| <= du_max = 1 V
    np.testing.assert_array_equal(qp.G[:nv], np.eye(nv))
    assert (qp.upper[1:nv] == 1.0).all() and (qp.lower[1:nv] == -1.0).all()
    # an infinite input limit is an infinite bound, not DAQP's 1e30
    free = IHMPC(model, Tuning(u_min=-np.inf, u_max=np.inf)).qp_data(*data[0])
    assert np.isinf(free.upper[nv:]).all() and np.isinf(free.lower[nv:]).all()


def test_qp_data_solved_by_piqp_gives_the_moves_of_solve(samples):
    """piqp on qp_data gives the moves of IHMPC(fast_path=False).solve (piqp inside, set up once) to 1e-7 V,
    and 1/2 du'P du + q'du + constant is the Solution's cost; the default path's answer (DAQP) is the
    optimum of the same QP: daqp on qp_data gives its moves, piqp's objective is never below it and at
    most 1e-5 (relative) above (along P's flat directions piqp's moves differ by up to 1e-2 V)."""
    model, t, data = samples
    fast, slow = IHMPC(model, t), IHMPC(model, t, fast_path=False)
    active = 0
    for x, u, y_sp in data:
        qp = slow.qp_data(x, u, y_sp)
        ref = slow.solve(x, u, y_sp)
        du = piqp_solve(qp)
        np.testing.assert_allclose(np.clip(du, qp.lower[:du.size], qp.upper[:du.size]), ref.du.ravel(), atol=1e-7)
        assert objective(qp, ref.du.ravel()) == pytest.approx(ref.cost, rel=1e-9, abs=1e-12)
        sol = fast.solve(x, u, y_sp)
        d = sol.du.ravel()
        assert (qp.G @ d >= qp.lower - 1e-9).all() and (qp.G @ d <= qp.upper + 1e-9).all()
        assert objective(qp, d) == pytest.approx(sol.cost, rel=1e-9, abs=1e-12)
        assert 0 <= (objective(qp, du) - objective(qp, d)) / max(1.0, sol.cost) + 1e-9 < 1e-5
        lo, hi = np.maximum(qp.lower, -1e30), np.minimum(qp.upper, 1e30)
        nv = d.size
        x_daqp, _, flag, _ = daqp.solve(qp.P, qp.q, qp.G[nv:], hi, lo, np.zeros(lo.size, dtype=np.intc))
        assert flag in (1, 4)
        np.testing.assert_allclose(x_daqp, d, atol=1e-7)
        active += sol.method == "active-set"
    assert 0 < active < len(data)  # both constrained and unconstrained samples were checked


def test_qp_data_hard_terminal_has_the_equalities(samples):
    """terminal="hard": A du = b are Eqs. 8-10 with zero slacks.  A 1 mrad step with wide input limits
    is feasible and piqp on qp_data gives solve's moves; with 1 V moves after a 20 deg step it is
    infeasible for both."""
    model, t, data = samples
    ns = model.ny + model.nun + model.ni
    wide = Tuning(du_max=100.0, u_min=-1e3, u_max=1e3)
    x, u, y_sp = np.zeros(model.nx), np.zeros(1), np.array([1e-3, 0.0])
    mpc = IHMPC(model, wide, terminal="hard")
    qp, sol = mpc.qp_data(x, u, y_sp), mpc.solve(x, u, y_sp)
    assert qp.A.shape == (ns, t.m * model.nu) and qp.b.shape == (ns,) and sol.solved
    d = sol.du.ravel()
    np.testing.assert_allclose(piqp_solve(qp), d, atol=1e-7)
    # the slacks the solution reports are A du - b: zero on the feasible hard problem
    np.testing.assert_allclose(qp.A @ d - qp.b, np.concatenate([sol.delta_y, sol.delta_un, sol.delta_i]),
                               atol=1e-12)
    assert np.abs(qp.A @ d - qp.b).max() < 1e-6 and objective(qp, d) == pytest.approx(sol.cost, rel=1e-9)
    x, u, y_sp = data[0]  # the first sample after the step: no move sequence meets (8)-(10) within 1 V
    mpc = IHMPC(model, t, terminal="hard")
    assert mpc.solve(x, u, y_sp).status & INFEASIBLE
    qp = mpc.qp_data(x, u, y_sp)
    s = piqp.DenseSolver()
    for k, v in PIQP_SETTINGS.items():
        setattr(s.settings, k, v)
    s.setup(np.asfortranarray(qp.P), qp.q, np.asfortranarray(qp.A), qp.b, np.asfortranarray(qp.G), qp.lower,
            qp.upper)
    assert s.solve() != piqp.PIQP_SOLVED


def test_step_timings_hook():
    """``PendulumController.step(..., timings=d)``: this sample's estimator and QP times (s); the
    voltage is the same with and without the hook."""
    a = PendulumController(P_SRV, start_mode=1)
    b = PendulumController(P_SRV, start_mode=1)
    d = {}
    for k in range(50):
        alpha = math.radians(2.0) * math.cos(0.1 * k)
        va = a.step(0.0, alpha, 0.1).Vm
        out = b.step(0.0, alpha, 0.1, timings=d)
        assert out.Vm == va and out.mode == 1
        assert 0 < d["qp"] < 0.1 and 0 < d["estimator"] < 0.1
        assert d["qp"] >= out.solve_time  # the hook's interval contains solve's own
    s = PendulumController(P_SRV)  # swing-up: no estimator, no QP
    s.step(0.0, math.pi, 0.0, timings=d)
    assert d == {"estimator": 0.0, "qp": 0.0}
