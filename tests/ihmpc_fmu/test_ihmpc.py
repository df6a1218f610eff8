"""IHMPC (Problem 1): optimality against an independent solve, constraints, variants, closed loop."""

from __future__ import annotations

import math

import clarabel
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp

from cosim.closed_loop import simulate
from cosim.signals import square_wave
from ihmpc_fmu import IHMPC, OPOM, Solution, Tuning
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.ihmpc import FALLBACK, INFEASIBLE, SOLVED
from ihmpc_fmu.outputs import BALANCE
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

P_DEFAULT = PendulumParameters.preset("srv02-rotpen")
DT = 0.002


@pytest.fixture(scope="module")
def model():
    return OPOM.from_parameters(P_DEFAULT, DT)


# ------------------------------------------------------------ independent reference
def reference_problem(model, tuning, x, u_prev, y_sp, terminal="slacked"):
    """Problem 1 written directly from Eq. 3 (finite form), Eqs. 8-10 and 14 with explicit
    slack variables z = [du (m nu), delta_y (ny), delta_un (nun), delta_i (ni)], solved with
    clarabel.  Returns (J, z)."""
    m, nu, ny, nx = tuning.m, model.nu, model.ny, model.nx
    nun, ni = model.nun, model.ni
    bl = model.blocks
    nv = m * nu
    slacked = terminal == "slacked"
    nz = nv + (ny + nun + ni if slacked else 0)
    iy, iun, ii = slice(nv, nv + ny), slice(nv + ny, nv + ny + nun), slice(nv + ny + nun, nz)
    # affine state predictions: x_j = X[j] @ z + x0[j]
    Xc, xc = np.zeros((nx, nz)), np.asarray(x, float).copy()
    preds = []
    for j in range(m):
        Bz = np.zeros((nx, nz))
        Bz[:, j * nu:(j + 1) * nu] = model.B
        Xc, xc = model.A @ Xc + Bz, model.A @ xc
        preds.append((Xc.copy(), xc.copy()))
    rows, consts, weights = [], [], []
    Qy = tuning.Qy
    for j in range(1, m + 1):
        Xj, xj = preds[j - 1]
        Rj = model.C @ Xj
        rj = model.C @ xj - y_sp
        if slacked:
            Rj = Rj.copy()
            Rj[:, iy] -= np.eye(ny)
            Rj[:, iun] -= model.Psi_un @ np.linalg.matrix_power(model.F_un, j - m)
            Rj[:, ii] -= (j - m) * model.dt * model.Psi_i
        rows.append(Rj)
        consts.append(rj)
        weights.append(Qy)
    Qbar = scipy.linalg.solve_discrete_lyapunov(
        model.F_st.T, model.F_st.T @ model.Psi_st.T @ Qy @ model.Psi_st @ model.F_st)
    Xm, xm = preds[-1]
    rows.append(Xm[bl["st"]])
    consts.append(xm[bl["st"]])
    weights.append(Qbar)
    Em = np.zeros((nv, nz))
    Em[:, :nv] = np.eye(nv)
    rows.append(Em)
    consts.append(np.zeros(nv))
    weights.append(np.kron(np.eye(m), tuning.R))
    if slacked:
        for sl, W in ((iy, tuning.Sy), (iun, tuning.Sun), (ii, tuning.Si)):
            E = np.zeros((sl.stop - sl.start, nz))
            E[:, sl] = np.eye(sl.stop - sl.start)
            rows.append(E)
            consts.append(np.zeros(sl.stop - sl.start))
            weights.append(W)
    Rm, r0, W = np.vstack(rows), np.concatenate(consts), scipy.linalg.block_diag(*weights)
    P = 2 * Rm.T @ W @ Rm
    q = 2 * Rm.T @ W @ r0
    const = float(r0 @ W @ r0)
    # equalities (8)-(10)
    Aeq, beq = [], []
    for key, sl, ref in (("s", iy, y_sp), ("un", iun, np.zeros(nun)), ("i", ii, np.zeros(ni))):
        Ak = Xm[bl[key]].copy()
        if slacked:
            Ak[:, sl] -= np.eye(sl.stop - sl.start)
        Aeq.append(Ak)
        beq.append(ref - xm[bl[key]])
    Aeq, beq = np.vstack(Aeq), np.concatenate(beq)
    # inequalities (14)
    T = np.zeros((nv, nz))
    T[:, :nv] = np.kron(np.tril(np.ones((m, m))), np.eye(nu))
    Id = np.zeros((nv, nz))
    Id[:, :nv] = np.eye(nv)
    dmax = np.tile(tuning.du_max, m)
    up = np.tile(np.asarray(u_prev, float), m)
    G = np.vstack([Id, -Id, T, -T])
    h = np.concatenate([dmax, dmax, np.tile(tuning.u_max, m) - up, up - np.tile(tuning.u_min, m)])
    A = sp.csc_matrix(np.vstack([Aeq, G]))
    b = np.concatenate([beq, h])
    cones = [clarabel.ZeroConeT(Aeq.shape[0]), clarabel.NonnegativeConeT(G.shape[0])]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = 1e-12
    s.tol_feas = 1e-12
    s.max_iter = 500
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(P)), q, A, b, cones, s).solve()
    z = np.asarray(sol.x)
    J = float(0.5 * z @ P @ z + q @ z + const)
    return J, z, str(sol.status)


def random_case(model, rng, tuning, log_amp=(-3.0, 0.0), near=False):
    """A reachable OPOM state (driven from rest by random moves), an input and a set point."""
    n = int(rng.integers(1, 150))
    amp = 10 ** rng.uniform(*log_amp)
    x = np.zeros(model.nx)
    for _ in range(n):
        x = model.A @ x + model.B @ (amp * rng.standard_normal(model.nu))
    u_prev = rng.choice([rng.uniform(-12, 12), 11.7, -11.9, 0.0], p=[0.7, 0.1, 0.1, 0.1])
    y_sp = np.array([rng.uniform(-0.6, 0.6), 0.0])
    if near:
        y_sp = np.array([(model.C @ x)[0] + rng.uniform(-0.01, 0.01), 0.0])
        u_prev = rng.uniform(-5, 5)
    return x, np.array([u_prev]), y_sp


@pytest.mark.parametrize("fast_path", [True, False], ids=["fast-path", "piqp"])
@pytest.mark.parametrize("tuning", [Tuning(), Tuning.paper(), Tuning(m=4, du_max=0.3)],
                         ids=["default", "paper", "m4"])
def test_solve_is_optimal_against_independent_problem(model, tuning, fast_path):
    rng = np.random.default_rng(7)
    ctrl = IHMPC(model, tuning, fast_path=fast_path)
    constrained = 0
    n = 200
    for _ in range(n):
        x, u_prev, y_sp = random_case(model, rng, tuning)
        sol = ctrl.solve(x, u_prev, y_sp)
        assert sol.status == SOLVED
        J_ref, z, status = reference_problem(model, tuning, x, u_prev, y_sp)
        assert status == "Solved"
        assert sol.cost >= 0.0
        # DAQP (active set) ends on the exact optimum; piqp (interior point, 1e-9 residuals) within 5e-5
        rel = 1e-6 if fast_path else 5e-5
        assert sol.cost == pytest.approx(J_ref, rel=rel, abs=1e-9)
        assert sol.cost <= J_ref * (1 + (1e-7 if fast_path else rel)) + 1e-9  # never worse than the reference
        # constraints (14) to 1e-9
        du = sol.du[:, 0]
        assert np.all(np.abs(du) <= tuning.du_max[0] + 1e-9)
        u = u_prev[0] + np.cumsum(du)
        assert np.all(u <= tuning.u_max[0] + 1e-9) and np.all(u >= tuning.u_min[0] - 1e-9)
        # slacks satisfy Eqs. 8-10 by construction: compare with the predicted terminal state
        xm = x.copy()
        for j in range(tuning.m):
            xm = model.A @ xm + model.B @ sol.du[j]
        np.testing.assert_allclose(sol.delta_y, xm[model.blocks["s"]] - y_sp, atol=1e-9)
        np.testing.assert_allclose(sol.delta_un, xm[model.blocks["un"]], atol=1e-9)
        np.testing.assert_allclose(sol.delta_i, xm[model.blocks["i"]], atol=1e-9)
        constrained += sol.method != "unconstrained"
    assert constrained >= n // 5  # constrained optima are exercised
    if fast_path:
        assert ctrl.solve(*random_case(model, rng, tuning)).method in ("unconstrained", "active-set")


def kkt_violation(ctrl, sol, x, y_sp):
    """Largest violation of the QP's KKT conditions at ``sol``: primal (V), and the stationarity residual
    with multipliers of the right sign relative to max(|c|, |P| |du|) (multipliers by non-negative least
    squares on the rows active to 1e-9 V; the third entry 0).  Independent of the solver that produced ``sol``."""
    dv = sol.du.ravel()
    c = ctrl._Fz @ np.concatenate([x, y_sp])
    lo, hi = ctrl.bounds(sol.u_prev)
    G = ctrl._G2
    g = G @ dv
    primal = max(0.0, float(np.max(lo - g)), float(np.max(g - hi)))
    upper, lower = g >= hi - 1e-9, g <= lo + 1e-9
    act = upper | lower
    grad = ctrl._P @ dv + c
    scale = max(1.0, float(np.abs(c).max()), float((np.abs(ctrl._P) @ np.abs(dv)).max()))  # the terms that cancel
    if not act.any():
        return primal, float(np.abs(grad).max()) / scale, 0.0
    # multipliers of the right sign (upper rows lam >= 0, lower lam <= 0) by non-negative least squares: a
    # degenerate active set (more active rows than free directions, e.g. at m = 20 with the moves and the
    # input sums at their limits together) has many multipliers, and plain least squares may pick one of
    # the wrong sign although a right one exists
    D = np.where(upper[act], 1.0, -1.0)
    mu, _ = scipy.optimize.nnls(G[act].T * D, -grad)
    station = float(np.abs(grad + G[act].T @ (D * mu)).max()) / scale
    return primal, station, 0.0


def test_daqp_returns_the_optimum_and_piqp_agrees(model):
    """DAQP's answer meets the KKT conditions (primal to 1e-9 V, stationarity and multiplier signs to
    1e-9 of the gradient's terms); piqp alone (interior point) reaches the same cost to 5e-5 and never a lower one."""
    rng = np.random.default_rng(3)
    tun = Tuning()
    fast, slow = IHMPC(model, tun), IHMPC(model, tun, fast_path=False)
    used = active_set = 0
    for k in range(100):
        x, u_prev, y_sp = random_case(model, rng, tun, (-6.0, -3.0) if k % 2 else (-3.0, 0.0), near=k % 2)
        a, b = fast.solve(x, u_prev, y_sp), slow.solve(x, u_prev, y_sp)
        assert not b.fast_path and b.method == "piqp"
        used += a.fast_path
        active_set += a.method == "active-set"
        assert max(kkt_violation(fast, a, x, y_sp)) <= 1e-9
        assert a.cost == pytest.approx(b.cost, rel=5e-5, abs=1e-10)
        assert a.cost <= b.cost * (1 + 1e-12) + 1e-12  # DAQP is never worse than piqp
    assert used == 100
    assert active_set >= 5


class BothSolvers:
    """The controller block's QP solved by DAQP (the answer used) and by piqp alone, each sample."""

    def __init__(self, model, tuning):
        self.fast, self.slow = IHMPC(model, tuning), IHMPC(model, tuning, fast_path=False)
        self.worst_kkt, self.methods = 0.0, {}

    def reset(self):
        self.fast.reset()
        self.slow.reset()

    def solve(self, x, u_prev, y_sp):
        a, b = self.fast.solve(x, u_prev, y_sp), self.slow.solve(x, u_prev, y_sp)
        assert a.status == SOLVED and b.status == SOLVED and b.method == "piqp"
        self.worst_kkt = max(self.worst_kkt, *kkt_violation(self.fast, a, x, y_sp))
        assert a.cost == pytest.approx(b.cost, rel=1e-2)
        assert a.cost <= b.cost * (1 + 1e-12)
        self.methods[a.method] = self.methods.get(a.method, 0) + 1
        return a


def test_daqp_serves_a_long_closed_loop_and_piqp_agrees(model):
    """6 s of the rig-like mismatch loop (limit cycle, both +-du_max saturated phases, a 40 deg
    step at 5 s): DAQP (warm-started from the previous active set) serves every sample and meets
    the KKT conditions at each; piqp alone on the same QPs is never lower and within 1e-2 (measured
    7.6e-4: its interior-point moves sit up to 0.12 V off along the flat directions, P has cond 3.7e8)."""
    ctrl = PendulumController(P_DEFAULT, Tuning(), start_mode=BALANCE)
    ctrl.mpc = both = BothSolvers(model, ctrl.tuning)
    r = simulate(P_DEFAULT, 6.0, controller=ctrl, x0=[0, math.radians(3.0), 0, 0],
                 theta_ref=square_wave(math.radians(20.0), 10.0), mismatch=RIG_MISMATCH)
    assert np.all(r["mode"] == BALANCE) and sum(both.methods.values()) == 3000
    assert both.worst_kkt <= 1e-9
    # samples with active rows: 136 at m = 20 with shaped steps (over 1000 at m = 9, steps as they are)
    assert both.methods.get("piqp", 0) == 0 and both.methods.get("active-set", 0) > 100


def test_reset_forgets_the_warm_start_not_the_answer(model):
    tun = Tuning()
    ctrl = IHMPC(model, tun)
    x, u_prev, y_sp = np.zeros(9), np.zeros(1), np.array([0.3, 0.0])
    warm = [ctrl.solve(x, u_prev, y_sp) for _ in range(2)][1]
    ctrl.reset()
    cold = ctrl.solve(x, u_prev, y_sp)
    assert warm.iterations == 1 and cold.iterations > 1  # the optimal active set is found again
    np.testing.assert_allclose(warm.du, cold.du, rtol=0, atol=1e-12)


def test_solution_unpacks_and_u(model):
    ctrl = IHMPC(model, Tuning())
    sol = ctrl.solve(np.zeros(9), [1.0], [0.1, 0.0])
    assert isinstance(sol, Solution)
    du, dy, dun, di, cost, status = sol
    assert du.shape == (Tuning().m, 1) and dy.shape == (2,) and dun.shape == (2,) and di.shape == (1,)
    assert isinstance(cost, float) and status == 0 and isinstance(sol.iterations, int)
    np.testing.assert_allclose(sol.u, 1.0 + du[0])
    assert sol.solve_time > 0


def test_qbar_in_controller_satisfies_eq12(model):
    ctrl = IHMPC(model, Tuning())
    F, Psi, Q = model.F_st, model.Psi_st, ctrl.Qy
    rhs = F.T @ Psi.T @ Q @ Psi @ F + F.T @ ctrl.Qbar @ F
    assert np.max(np.abs(ctrl.Qbar - rhs)) <= 1e-10 * np.max(np.abs(ctrl.Qbar))


# ------------------------------------------------------------ hard terminal constraints
def test_hard_infeasible_after_set_point_step_where_slacked_is_feasible(model):
    tun = Tuning()
    hard, soft = IHMPC(model, tun, terminal="hard"), IHMPC(model, tun)
    x, u_prev, y_sp = np.zeros(9), np.zeros(1), np.array([math.radians(20.0), 0.0])
    h, s = hard.solve(x, u_prev, y_sp), soft.solve(x, u_prev, y_sp)
    assert h.status & ~FALLBACK == INFEASIBLE and h.status & FALLBACK
    assert s.status == SOLVED and abs(s.delta_y[0]) > 0.1
    # the fallback move meets every constraint and is finite
    assert np.all(np.isfinite(h.du)) and np.all(np.abs(h.du) <= 1.0) and np.isfinite(h.cost)


def test_hard_infeasible_for_inconsistent_unstable_copies(model):
    # x_un holds the unstable pole once per output: copies that disagree cannot both reach 0
    tun = Tuning()
    x = np.zeros(9)
    x[model.blocks["un"]] = [1e-3, 0.0]
    h = IHMPC(model, tun, terminal="hard").solve(x, [0.0], [0.0, 0.0])
    s = IHMPC(model, tun).solve(x, [0.0], [0.0, 0.0])
    assert h.status & ~FALLBACK == INFEASIBLE
    assert s.status == SOLVED and np.all(np.isfinite(s.du))


def test_hard_feasible_meets_terminal_equalities(model):
    tun = Tuning(du_max=100.0, u_min=-1e3, u_max=1e3)
    h = IHMPC(model, tun, terminal="hard").solve(np.zeros(9), [0.0], [1e-3, 0.0])
    assert h.status == SOLVED
    np.testing.assert_allclose(h.delta_y, 0.0, atol=1e-7)
    np.testing.assert_allclose(h.delta_un, 0.0, atol=1e-7)
    np.testing.assert_allclose(h.delta_i, 0.0, atol=1e-7)
    J_ref, _, status = reference_problem(model, tun, np.zeros(9), np.zeros(1), np.array([1e-3, 0.0]), "hard")
    assert h.cost == pytest.approx(J_ref, rel=1e-5)


def test_fallback_walks_back_into_the_box(model):
    ctrl = IHMPC(model, Tuning())
    du = ctrl.fallback(np.array([14.5]))
    np.testing.assert_allclose(du[:4, 0], [-1.0, -1.0, -0.5, 0.0])
    np.testing.assert_allclose(ctrl.fallback(np.array([3.0])), 0.0)


# ------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "changes,field",
    [
        (dict(m=0), "'m'"),
        (dict(m=2.5), "'m'"),
        (dict(Qy=np.diag([1.0, -1.0])), "'Qy'"),
        (dict(Qy=[[1.0, 2.0], [0.0, 1.0]]), "'Qy'"),
        (dict(R=0.0), "'R'"),
        (dict(Sun=[1.0, float("nan")]), "'Sun'"),
        (dict(u_min=12.0, u_max=12.0), "'u_min'"),
        (dict(du_max=0.0), "'du_max'"),
        (dict(du_max=float("nan")), "'du_max'"),
        (dict(dt=float("nan")), "'dt'"),
        (dict(Rk=np.full((2, 2), np.nan)), "'Rk'"),
    ],
)
def test_bad_tuning_raises_naming_field(changes, field):
    with pytest.raises(ValueError, match=field):
        Tuning(**changes)
    with pytest.raises(ValueError, match=field):
        Tuning().replace(**changes)


def test_paper_tuning_is_the_chapter():
    t = Tuning.paper()
    assert t.m == 9 and t.dt == 0.002
    np.testing.assert_array_equal(t.Qy, np.diag([1.0, 600.0]))
    np.testing.assert_array_equal(t.R, [[0.098]])
    np.testing.assert_array_equal(t.Sy, np.diag([1e5, 1e4]))
    np.testing.assert_array_equal(t.Sun, np.diag([1e2, 6e4]))
    np.testing.assert_array_equal(t.Si, [[1e2]])
    np.testing.assert_array_equal(t.Qk, np.eye(9))
    np.testing.assert_array_equal(t.Rk, 2.4e-6 * np.eye(2))
    assert t.u_min[0] == -12 and t.u_max[0] == 12 and t.du_max[0] == 1


@pytest.mark.parametrize(
    "changes,field",
    [
        (dict(Qy=np.eye(3)), "'Qy'"),
        (dict(Sun=np.eye(3)), "'Sun'"),
        (dict(Si=np.eye(2)), "'Si'"),
        (dict(R=np.eye(2)), "'R'"),
        (dict(du_max=[1.0, 1.0]), "'du_max'"),
        (dict(Qk=np.eye(4)), "'Qk'"),
        (dict(dt=0.01), "'dt'"),
    ],
)
def test_bad_shapes_against_model(model, changes, field):
    with pytest.raises(ValueError, match=field):
        IHMPC(model, Tuning(**changes))


def test_bad_terminal_and_args(model):
    with pytest.raises(ValueError, match="terminal"):
        IHMPC(model, Tuning(), terminal="soft")
    ctrl = IHMPC(model, Tuning())
    good = (np.zeros(9), np.zeros(1), np.zeros(2))
    for k, name in enumerate(("x", "u_prev", "y_sp")):
        bad = list(good)
        bad[k] = bad[k].copy()
        bad[k][0] = np.nan
        with pytest.raises(ValueError, match=name):
            ctrl.solve(*bad)
        bad[k] = np.zeros(bad[k].size + 1)
        with pytest.raises(ValueError, match=name):
            ctrl.solve(*bad)
    with pytest.raises(ValueError, match="u_prev"):
        ctrl.solve(np.zeros(9), [np.inf], [0.0, 0.0])


# ------------------------------------------------------------ closed loop
def balance_run(tuning, duration, period=10.0, mismatch=None):
    """The controller block in balance mode from alpha = 3 deg, +-20 deg square wave of ``period`` s;
    returns (the loop's record, the fall time (s) or None)."""
    ctrl = PendulumController(P_DEFAULT, tuning, start_mode=BALANCE)
    r = simulate(P_DEFAULT, duration, controller=ctrl, x0=[0, math.radians(3.0), 0, 0],
                 theta_ref=square_wave(math.radians(20.0), period), mismatch=mismatch, stop_angle=math.radians(45.0))
    return r, (r["time"][-1] + DT if len(r["time"]) < round(duration / DT) else None)


def arm_error(r):
    return np.degrees(r["theta_true"] - r["theta_ref"])


def half_period_errors(r, period=10.0):
    """Max |theta - ref| (deg) over the last 0.25 s of each half period."""
    t, e = r["time"], arm_error(r)
    ends = [(h + 1) * period / 2 for h in range(int(round(t[-1] / (period / 2))))]
    return [float(np.max(np.abs(e[(t >= a - 0.25) & (t < a - 0.01)]))) for a in ends]


def mean_errors(r, period=10.0, window=2.0):
    """Mean theta - ref (deg) over the last ``window`` s of each half period."""
    t, e = r["time"], arm_error(r)
    ends = [(h + 1) * period / 2 for h in range(int(round(t[-1] / (period / 2))))]
    return [float(np.mean(e[(t >= a - window) & (t < a)])) for a in ends]


def test_closed_loop_default_tracks_square_wave_nominal():
    r, fell = balance_run(Tuning(), 30.0)
    assert fell is None
    assert np.all(r["qp_status"] == SOLVED)
    assert max(half_period_errors(r)) < 0.5
    after = r["time"] > 1.0
    assert np.max(np.abs(np.degrees(r["alpha_true"][after]))) < 2.0
    assert np.max(np.abs(r["du"])) <= 1.0 + 1e-9 and np.max(np.abs(r["Vm"])) <= 12.0 + 1e-9
    # slacks go to about zero at the end of each half period
    dun = np.maximum(np.abs(r["delta_un_1"]), np.abs(r["delta_un_2"]))
    dy = np.maximum(np.abs(r["delta_y_theta"]), np.abs(r["delta_y_alpha"]))
    for h in range(6):
        w = (r["time"] >= (h + 1) * 5 - 0.25) & (r["time"] < (h + 1) * 5 - 0.01)
        assert np.max(dun[w]) < 1e-4 and np.max(dy[w]) < 1e-4  # measured 5.3e-5 (its peak 0.017)


RIG_MISMATCH = Mismatch.rig_like(P_DEFAULT).replace(tau_coulomb=5e-3, V_deadzone=0.1, scales={"Beq": 1.5})


def test_closed_loop_default_with_rig_mismatch_stays_stable():
    """Quantization + half-count noise + 5e-3 N.m Coulomb + 0.1 V dead zone + 1.5 x Beq.

    Looser tolerance, measured: the loop limit-cycles (about 3 Hz, alpha std about 1.1 deg), the
    mean arm error over the last 2 s of each half period stays below 2.5 deg (measured 1.51 deg:
    the friction-slowed approach, not an offset; see the next test)."""
    r, fell = balance_run(Tuning(), 20.0, mismatch=RIG_MISMATCH)
    assert fell is None
    assert np.all(r["qp_status"] == SOLVED)
    after = r["time"] > 1.0
    assert np.max(np.abs(np.degrees(r["alpha_true"][after]))) < 4.0
    assert max(abs(e) for e in mean_errors(r)) < 2.5
    assert np.max(np.abs(r["du"])) <= 1.0 + 1e-9 and np.max(np.abs(r["Vm"])) <= 12.0 + 1e-9


def test_closed_loop_default_with_rig_mismatch_is_offset_free_on_average():
    """Same full mismatch, +-20 deg steps 12 s apart.  Measured: from 4 s after each step on the
    loop is in its stick-slip limit cycle (alpha std 1.2 deg, theta std 1.3-1.4 deg); from 5 s
    after each step on, the mean arm error over every 2 s window is within +-0.13 deg: no offset."""
    r, fell = balance_run(Tuning(), 24.0, period=24.0, mismatch=RIG_MISMATCH)
    assert fell is None
    t, e = r["time"], arm_error(r)
    for h in range(2):
        for a in (5.0, 7.0, 9.0):
            w = (t >= 12.0 * h + a) & (t < 12.0 * h + a + 2.0)
            assert abs(np.mean(e[w])) < 0.5


def test_closed_loop_default_offset_free_with_parameter_mismatch():
    """Plant damping 1.5 x and Coulomb friction (no noise, no dead zone): offset-free."""
    r, fell = balance_run(Tuning(), 20.0, mismatch=Mismatch(tau_coulomb=5e-3, scales={"Beq": 1.5}))
    assert fell is None
    assert max(abs(e) for e in mean_errors(r, window=1.0)) < 0.5
    assert np.max(np.abs(np.degrees(r["alpha_true"][r["time"] > 1.0]))) < 2.5


@pytest.mark.parametrize("m", [3, 9, 15])
def test_paper_tuning_lets_the_pendulum_fall_on_our_model(m):
    """Measured: with the chapter's slack weights (S_un = diag(1e2, 6e4), S_i = 1e2) the nominal
    nonlinear SRV02 + ROTPEN plant falls (|alpha| > 45 deg) within 0.44-0.60 s from
    alpha = 3 deg, for every m in 3..15; the default's larger slack weights balance it."""
    _, fell = balance_run(Tuning.paper().replace(m=m), 2.0)
    assert fell is not None and fell < 1.0


def test_a_tuning_of_another_realization_than_the_model_is_refused():
    from ihmpc_fmu.opom import OPOM

    model = OPOM.from_parameters(PendulumParameters.preset(), 0.002, "residue")
    with pytest.raises(ValueError, match="'realization' = 'output' differs from the model's 'residue'"):
        IHMPC(model, Tuning())
    assert IHMPC(model, Tuning(realization="residue")).model is model
