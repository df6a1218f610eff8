"""The native runtime's size caps are the documented bounds: m up to Tuning's M_MAX (100) runs bit for bit,
and a design beyond the caps is refused before the run, naming the parameter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.native import design
from ihmpc_fmu.native.runtime import MAX_DELAY, MAX_NC, MAX_NX, NativeController, State
from ihmpc_fmu.outputs import BALANCE
from ihmpc_fmu.tuning import IO_DELAY_MAX, M_MAX, Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import PendulumSimulator

P = PendulumParameters.preset("srv02-rotpen")


def test_m_at_the_top_of_its_range_runs_bit_for_bit(native_lib, tmp_path):
    """m = 100 with the preset's travel limit (212 QP rows): a 45 deg arm step from near upright with du_max =
    0.2 V, the QP's rows active; C and Python equal at every sample."""
    py = PendulumController(P, Tuning.preset().replace(m=M_MAX, du_max=0.2), start_mode=BALANCE)
    c = NativeController(native_lib, design.write_design(tmp_path / "m100.dat", py), start_mode=BALANCE)
    assert py.mpc._nc == 212
    sim = PendulumSimulator(P, x0=np.array([0.0, 0.05, 0.0, 0.0]), dt=0.002)
    meas, rows = sim.measure(), []
    for k in range(300):
        a = py.step(*meas, math.radians(45.0) if k >= 20 else 0.0)
        b = c.step(*meas, math.radians(45.0) if k >= 20 else 0.0)
        rows.append(((a.Vm, a.mode, a.qp_status, a.qp_iterations), (b.Vm, b.mode, b.qp_status, b.qp_iterations)))
        meas = sim.step(a.Vm, 0.0)
    assert [r[1] for r in rows] == [r[0] for r in rows]
    assert all(r[0][1] == BALANCE and r[0][2] == 0 for r in rows) and sum(r[0][3] > 0 for r in rows) > 100


def test_the_caps_hold_every_documented_value():
    assert (design.MAX_NX, design.MAX_NC, design.MAX_DELAY) == (MAX_NX, MAX_NC, MAX_DELAY)  # as ihmpc_runtime.h
    assert len(State().sense) == MAX_NC and IO_DELAY_MAX <= MAX_DELAY
    assert 2 * M_MAX - 1 + 1 + 2 * 6 <= MAX_NC  # the longest horizon with the preset's 6 travel points


@pytest.mark.parametrize("sizes, named", [
    ((9, 130, 271, 0), "parameter 'm' = 130: the native runtime takes QPs of up to 256 rows, this one has 271"),
    ((40, 20, 52, 0), "parameter 'realization': an OPOM of order 40"),
    ((9, 20, 52, 33), "parameter 'io_delay' = 33: the native runtime takes up to 32 samples"),
    ((9, 20, 52, 0, 201), "LQ-MPC horizon = 201: the native runtime takes 1..200"),
])
def test_a_design_beyond_the_caps_is_refused_naming_the_parameter(sizes, named):
    with pytest.raises(ValueError, match=f"^{named}"):
        design.check_sizes(*sizes)
