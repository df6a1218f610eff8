"""The native runtime's baseline balance laws (c/lqmpc_law.c, c/lqr_law.c) under the IHMPC's supervisor,
through ctypes, against PendulumController with the same law: bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ihmpc_fmu.blocks import balance_law
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.native.design import write_design
from ihmpc_fmu.native.runtime import NativeController, NativeError, State
from ihmpc_fmu.outputs import BALANCE, FAULT, SWING_UP
from ihmpc_fmu.tuning import Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import PendulumSimulator

P = PendulumParameters.preset("srv02-rotpen")
LAWS = ("lqmpc", "lqr")


@pytest.fixture(scope="module")
def lib(native_lib):
    return native_lib


@pytest.fixture(scope="module")
def designs(tmp_path_factory):
    d, t = tmp_path_factory.mktemp("law_designs"), Tuning.preset()
    return {law: write_design(d / f"{law}.dat", PendulumController(P, t, balance=balance_law(law, P, t)))
            for law in LAWS}


def python_controller(law, **tuning):
    t = Tuning.preset().replace(**tuning)
    return PendulumController(P, t, balance=balance_law(law, P, t))


def category(fault: str) -> int:
    """The native fault code of a Python fault message."""
    if not fault:
        return 0
    return 2 if fault.startswith("too many") else (1 if fault.startswith("non-finite") else 3)


def closed_loop(py, c, n=4200):
    """Both controllers on the readings of the nonlinear plant driven by the Python one, from hanging: swing-up,
    catch, a 20 deg arm step at 3 s, a non-finite reading in swing-up (sample 200) and in balance (2600), a jump
    no pendulum makes in balance (3400), then non-finite readings from 4000 on (fault)."""
    sim = PendulumSimulator(P, x0=np.array([0.0, math.pi, 0.0, 0.0]), dt=0.002)
    meas, rows = sim.measure(), []
    for k in range(n):
        theta, alpha = meas
        if k in (200, 2600) or k >= 4000:
            alpha = math.nan
        elif k == 3400:
            theta += 0.5
        ref = math.radians(20.0) if k >= 1500 else 0.0
        a, b = py.step(theta, alpha, ref), c.step(theta, alpha, ref)
        rows.append(((a.Vm, a.mode, a.qp_status, a.qp_iterations, a.cost, category(a.fault)),
                     (b.Vm, b.mode, b.qp_status, b.qp_iterations, b.cost, b.fault)))
        meas = sim.step(a.Vm, 0.0)
    return rows


@pytest.mark.parametrize("law", LAWS)
def test_closed_loop_with_glitches_and_a_fault_is_bit_for_bit(lib, designs, law):
    """Every sample: Vm, mode, QP status and iterations, cost and fault code equal (Vm to the bit)."""
    rows = closed_loop(python_controller(law), NativeController(lib, designs[law]))
    py, c = (np.array([r[i] for r in rows]) for i in (0, 1))
    np.testing.assert_array_equal(c, py)
    modes = py[:, 1]
    assert set(np.unique(modes)) == {SWING_UP, BALANCE, FAULT} and np.all(modes[1000:4000] == BALANCE)
    assert {int(f) for f in py[[200, 2600, 3400], 5]} == {1, 3} and py[4005, 5] == 2 and py[-1, 0] == 0.0
    if law == "lqmpc":
        assert np.count_nonzero(py[:, 3] > 0) > 10  # DAQP ran (active rows: the moves recomputed on them)
        assert np.max(np.abs(np.diff(py[1000:4000, 0]))) <= 1.0 + 1e-12
    else:
        assert np.all(py[:, 2] == -1)  # no QP


@pytest.mark.parametrize("law", LAWS)
def test_state_copy_repeats_a_balancing_run_bit_for_bit(lib, designs, law):
    c = NativeController(lib, designs[law], start_mode=BALANCE)
    seq = [(0.001 * k, 0.05 * math.cos(k / 30), 0.1) for k in range(600)]
    for row in seq[:300]:
        c.step(*row)
    snap = c.get_state()
    assert all(v != 0.0 for v in snap.law_z)  # the law's estimate (Kalman prediction, velocity filters)
    saved = bytes(snap)
    first = [c.step(*row).Vm for row in seq[300:]]
    c.set_state(State.from_buffer_copy(saved))
    assert [c.step(*row).Vm for row in seq[300:]] == first


@pytest.mark.parametrize("law", LAWS)
def test_a_baseline_needs_a_symmetric_voltage_limit(lib, designs, law):
    with pytest.raises(ValueError, match="needs u_min < 0 < u_max"):
        python_controller(law, u_min=1.0, u_max=4.0)
    with pytest.raises(NativeError, match=rf"balance law '{law}' needs u_min < 0 < u_max .* u_min = 1 V"):
        NativeController(lib, designs[law], u_min=1.0, u_max=4.0)


def test_overridden_limits_are_the_laws_limits(lib, designs):
    """u_max set at initialization bounds the LQ-MPC's moves as in the Python law built with it."""
    py = python_controller("lqmpc", u_min=-2.0, u_max=2.0, du_max=0.5)
    c = NativeController(lib, designs["lqmpc"], u_min=-2.0, u_max=2.0, du_max=0.5)
    rows = closed_loop(py, c, n=1500)
    np.testing.assert_array_equal(np.array([r[1] for r in rows]), np.array([r[0] for r in rows]))
    assert max(abs(r[0][0]) for r in rows) <= 2.0
