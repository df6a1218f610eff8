"""The whole controller block (supervisor + Kalman + IHMPC) against the nonlinear plant."""

import math

import numpy as np
import pytest

from cosim.closed_loop import simulate
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE, FAULT, SWING_UP
from ihmpc_fmu.tuning import Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

DEG = math.pi / 180


def test_handover_state_reproduces_the_linear_free_response():
    p = PendulumParameters.preset()
    c = PendulumController(p)
    m = c.model
    rng = np.random.default_rng(4)
    for _ in range(20):
        z = rng.uniform([-1, -0.3, -3, -3], [1, 0.3, 3, 3])
        u = rng.uniform(-5, 5)
        x = c.opom_state(z, u)
        zk, forced = z.copy(), np.zeros(4)
        for k in range(60):
            want = zk[:2] + forced[:2]
            got = m.C @ np.linalg.matrix_power(m.A, k) @ x
            np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)
            zk = c._Ad @ zk
            forced = c._Ad @ forced + c._Bd[:, 0] * u


@pytest.mark.parametrize("preset, catch_by", [("srv02-rotpen", 4.0), ("qube-servo2", 3.0)])
@pytest.mark.parametrize("rig_like", [False, True])
def test_swing_up_catch_and_balance_from_hanging(preset, catch_by, rig_like):
    p = PendulumParameters.preset(preset)
    mismatch = Mismatch.rig_like(p, noise_seed=2) if rig_like else None
    r = simulate(p, 10.0, mismatch=mismatch)  # hanging at rest, theta_ref = 0
    mode, t = r["mode"], r["time"]
    assert mode[0] == SWING_UP
    k = int(np.argmax(mode == BALANCE))
    assert mode[k] == BALANCE and t[k] < catch_by
    assert np.all(mode[k:] == BALANCE)  # caught once, never fell
    alpha = (r["alpha_true"] + math.pi) % (2 * math.pi) - math.pi
    settle = k + int(1.5 / 0.002)
    assert np.max(np.abs(alpha[settle:])) < 2 * DEG
    assert np.all(r["qp_status"][k:] == 0)
    assert np.max(np.abs(np.diff(r["Vm"]))) <= 1.0 + 1e-9  # the rig's move limit, in every mode
    assert np.max(np.abs(r["Vm"])) <= 12.0
    assert abs(r["theta_true"][-1]) < 2 * DEG  # and the arm comes back to its set point


def test_first_balance_move_after_the_catch_is_small():
    p = PendulumParameters.preset()
    r = simulate(p, 4.0)
    k = int(np.argmax(r["mode"] == BALANCE))
    # bumpless: the estimator starts where the pendulum is, so the move at the switch is no
    # larger than the swing-up's own moves and within du_max
    assert abs(r["du"][k]) <= 1.0 + 1e-12
    assert abs(r["delta_y_theta"][k]) < 1.0


def test_nan_measurement_holds_the_input_then_latches_a_fault():
    p = PendulumParameters.preset()
    c = PendulumController(p, start_mode=BALANCE)
    for _ in range(50):
        out = c.step(0.0, 2 * DEG, 0.0)
    u_held = out.Vm
    outs = [c.step(0.0, math.nan, 0.0) for _ in range(10)]
    assert all(o.Vm == u_held and o.mode == BALANCE for o in outs[:5])
    assert all(o.mode == FAULT for o in outs[5:])
    assert outs[5].fault and outs[0].fault.startswith("non-finite")
    ramp = [o.Vm for o in outs[5:]]
    assert np.all(np.abs(np.diff([u_held, *ramp])[1:]) <= 1.0)
    assert all(math.isfinite(v) for v in ramp)
    assert [c.step(0.0, 0.0, 0.0).mode for _ in range(3)] == [FAULT] * 3


def test_snapshot_restores_the_controller():
    p = PendulumParameters.preset()
    assert PendulumController(p, Tuning(m=9)).snapshot()["qp_sense"] == [0] * 17  # 9 moves, 8 input sums
    # m = 20: 20 moves, 19 sums, the travel slack and 2 x 6 travel rows
    assert PendulumController(p).snapshot()["qp_sense"] == [0] * 52
    c = PendulumController(p, start_mode=BALANCE)
    for k in range(100):
        c.step(0.001 * k, 2 * DEG * math.cos(k / 10), 0.1)
    snap = c.snapshot()
    a = [c.step(0.1, 0.01, 0.1).Vm for _ in range(50)]
    c.restore(snap)
    b = [c.step(0.1, 0.01, 0.1).Vm for _ in range(50)]
    np.testing.assert_array_equal(a, b)  # bit for bit: the snapshot carries the QP's warm start
