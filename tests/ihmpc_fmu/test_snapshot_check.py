"""PendulumController.restore (and its balance laws') checks every field of a snapshot before it takes
any: a bad one is a ValueError naming it, and the controller runs on as if it had never seen it."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from ihmpc_fmu.blocks import balance_law
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE
from ihmpc_fmu.tuning import Tuning
from plant_fmu import PendulumParameters

P = PendulumParameters.preset()


def controller(law="ihmpc"):
    c = PendulumController(P, start_mode=BALANCE, balance=balance_law(law, P, Tuning()))
    for k in range(5):
        c.step(0.001 * k, 0.05 - 0.002 * k, 0.0)
    return c


def run(c, n=30):
    return [c.step(0.001 * k, 0.04, 0.0).Vm for k in range(n)]


def refused(law, edit, named):
    c, twin = controller(law), controller(law)
    snap = copy.deepcopy(c.snapshot())
    edit(snap)
    with pytest.raises(ValueError) as e:
        c.restore(snap)
    assert named in str(e.value), str(e.value)
    assert run(c) == run(twin)


def put(key, value, index=None):
    def edit(snap):
        if index is None:
            snap[key] = value
        else:
            snap[key] = list(snap[key])
            snap[key][index] = value
    return edit


@pytest.mark.parametrize("edit, named", [
    (put("u", 1e6), "'u' = 1000000.0 V (the held input) is outside the limits [-12, 12] V"),
    (put("u", math.nan), "'u' = nan V is not finite"),
    (put("kf_x", math.nan, 3), "kf_x[3] = nan (Kalman estimate) is not finite within 1e+09"),
    (put("kf_x", [0.0] * 5), "'kf_x' (Kalman estimate) has shape (5,), expected (9,)"),
    (put("qp_sense", 5, 0), "qp_sense[0] = 5 (QP warm start) is not a constraint state of row 0"),
    (lambda snap: snap.update(qp_sense=[3] * len(snap["qp_sense"])), " active rows, more than the "),
    (put("vel", [0.0, math.inf, 0.0, 0.0]), "vel.theta_rate' = inf (velocity estimator)"),
    (put("vel", [None, 2.0, 0.0, 0.0]), "vel.theta_rate = 2.0 before any sample"),
    (put("mode", 4), "'mode' = 4 (supervisor mode) is not an integer in [0, 2]"),
    (put("bad", 99), "'bad' = 99 (leaky count of bad samples) is not an integer in [0, 20]"),
    (put("catches", -3), "'catches' = -3"),
    (put("started", 2), "'started' = 2 is not a boolean"),
    (lambda s: s.pop("falls"), "snapshot field 'falls' is missing"),
])
def test_a_bad_field_of_the_ihmpc_controller_is_refused_by_name(edit, named):
    refused("ihmpc", edit, named)


@pytest.mark.parametrize("law, edit, named", [
    ("lqr", put("lqr_vel", [0.0, math.nan, 0.0, 0.0]), "lqr_vel.theta_rate' = nan"),
    ("lqmpc", put("z", [0.0, math.nan, 0.0, 0.0]), "z[1] = nan (Kalman prediction)"),
    ("lqmpc", put("z", [0.0] * 3), "'z' (Kalman prediction) has shape (3,), expected (4,)"),
])
def test_a_bad_field_of_a_baseline_law_is_refused_by_name(law, edit, named):
    refused(law, edit, named)


def test_a_good_snapshot_still_repeats_a_run_bit_for_bit():
    c = controller()
    snap = c.snapshot()
    a = run(c, 100)
    c.restore(snap)
    np.testing.assert_array_equal(run(c, 100), a)


@pytest.mark.parametrize("snap, message", [
    ("garbage", "'energy' = 'garbage' must be (raised, armed, last_rate, last_deficit)"),
    ((math.nan, False, 0.0, 0.0), "snapshot field 'energy.raised' = nan J (energy target raise) is not finite"),
    ((0.0, False, True, 0.0), "snapshot field 'energy.last_rate' = True is not a number"),
    ((0.0, False, 0.0, 1e10), "snapshot field 'energy.last_deficit' = 10000000000.0 J is not finite within 1e+09"),
    ((0.0, 2, 0.0, 0.0), "snapshot field 'energy.armed' = 2 is not a boolean"),
    ((1.0, False, 0.0, 0.0), "'energy.raised' = 1.0 J must be in [0, E_raise_max = 0.063]"),
    ((0.0, False, 0.0, -1.0), "and 'energy.last_deficit' = -1.0 J >= 0"),
])
def test_the_energy_target_refuses_a_state_by_field(snap, message):
    from ihmpc_fmu.supervisor import EnergyTarget, SwingUpSettings

    target = EnergyTarget(SwingUpSettings())
    with pytest.raises(ValueError) as e:
        target.checked(snap)
    assert message in str(e.value), str(e.value)
    assert target.checked((0.063, True, -2.5, 0.01)) == (0.063, True, -2.5, 0.01)


@pytest.mark.parametrize("snap, message", [
    ([1.0, 0.0], "'move' = [1.0, 0.0] (the set point's move) must be [started, r, v, goal, a]"),
    ([0.5, 0.0, 0.0, 0.0, 1.0], "snapshot field 'move.started' = 0.5 (the set point's move) is not 0 or 1"),
    ([1.0, math.inf, 0.0, 0.0, 1.0], "snapshot field 'move.r' = inf (the set point's move) is not finite"),
    ([1.0, 0.0, "x", 0.0, 1.0], "snapshot field 'move.v' = 'x' is not a number"),
    ([1.0, 0.0, 0.0, False, 1.0], "snapshot field 'move.goal' = False is not a number"),
    ([1.0, 0.0, 0.0, 0.0, -1.0], "snapshot field 'move.a' = -1.0 rad/s^2 (the move's acceleration) must be >= 0"),
])
def test_the_set_point_move_refuses_a_state_by_field(snap, message):
    from ihmpc_fmu.reference import MoveShaper

    shaper = MoveShaper(0.002, 1.0, 1.0, 10.0, 1.0)
    with pytest.raises(ValueError) as e:
        shaper.set_state(snap)
    assert message in str(e.value), str(e.value)
    assert shaper.state() == [0.0, 0.0, 0.0, 0.0, 10.0]  # a refused state changes nothing
    shaper.set_state([1, 0.5, 0.1, 1.0, 2.0])
    assert shaper.state() == [1.0, 0.5, 0.1, 1.0, 2.0]
