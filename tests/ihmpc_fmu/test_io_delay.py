"""A declared input/output delay (Tuning.io_delay): the design accounts for n samples between the
controller's output and the plant's use of it (docs/controller.md, "A declared delay")."""

import math

import numpy as np
import pytest

from cosim.closed_loop import simulate
from cosim.metrics import level_end_errors
from cosim.signals import square_wave
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE, SWING_UP
from ihmpc_fmu.tuning import Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

P = PendulumParameters.preset("srv02-rotpen")
FULL = Mismatch.rig_like(P).replace(tau_coulomb=5e-3, V_deadzone=0.1, scales={"Beq": 1.5})
X0 = (0.0, 0.05, 0.0, 0.0)


def balance_effort(declared: int, real: int) -> tuple[float, float]:
    """(fraction of samples with |du| at its limit, Vm std in V) over 3-6 s of balance at theta_ref = 0."""
    c = PendulumController(P, Tuning(io_delay=declared), start_mode=BALANCE)
    r = simulate(P, 6.0, controller=c, x0=X0, mismatch=Mismatch.rig_like(P, noise_seed=1), delay=real,
                 stop_angle=math.radians(45.0))
    assert len(r["time"]) == 3000, "fell"
    w = r["time"] >= 3.0
    return float(np.mean(np.abs(r["du"][w]) >= 0.999)), float(np.std(r["Vm"][w]))


def test_five_samples_declared_balance_without_a_limit_cycle():
    at_limit, vm_std = balance_effort(5, 5)
    assert at_limit <= 0.01 and vm_std < 0.35
    undeclared, undeclared_std = balance_effort(0, 5)  # the same delay not declared: the limit cycle
    assert undeclared > 0.3 and undeclared_std > 5.0


def test_five_samples_declared_reach_every_level_on_the_full_mismatch():
    """+-20 deg square wave, 5 samples declared and real: every level reached within 1 deg, and the set-point
    changes do not ride the 1 V move limit (|du| at it in <= 1 % of the samples; measured 0 %, 9.5 % at m = 9)."""
    c = PendulumController(P, Tuning(io_delay=5), start_mode=BALANCE)
    r = simulate(P, 11.0, controller=c, x0=X0, mismatch=FULL, delay=5, stop_angle=math.radians(45.0),
                 theta_ref=square_wave(math.radians(20.0), 5.0, start=1.0))
    assert len(r["time"]) == 5500, "fell"
    ends = level_end_errors(r["time"], r["theta_true"], r["theta_ref"], start=1.0)[:-1]
    assert len(ends) == 3 and np.degrees(np.max(ends)) <= 1.0
    assert np.degrees(np.max(np.abs(r["alpha_true"][r["time"] > 1.0]))) < 3.0
    assert np.mean(np.abs(r["du"][r["time"] >= 1.0]) >= 0.999) <= 0.01


def test_ten_samples_declared_stay_balanced():
    c = PendulumController(P, Tuning(io_delay=10), start_mode=BALANCE)
    r = simulate(P, 6.0, controller=c, x0=X0, mismatch=FULL, delay=10, stop_angle=math.radians(45.0))
    assert len(r["time"]) == 3000
    assert np.degrees(np.max(np.abs(r["alpha_true"][r["time"] > 2.0]))) < 2.0


@pytest.mark.parametrize("preset", ["srv02-rotpen", "qube-servo2"])
def test_swing_up_catches_through_a_declared_delay(preset):
    """10 samples of delay, declared: the pump and the catch test on the state predicted over the pending
    voltages, the hand-over with them; caught before 2 s and held."""
    p = PendulumParameters.preset(preset)
    r = simulate(p, 4.0, controller=PendulumController(p, Tuning(io_delay=10)), delay=10,
                 mismatch=Mismatch.rig_like(p, noise_seed=1))
    k = int(np.argmax(r["mode"] == BALANCE))
    assert r["mode"][0] == SWING_UP and r["mode"][k] == BALANCE and r["time"][k] < 2.0
    assert np.all(r["mode"][k:] == BALANCE)
    alpha = (r["alpha_true"] + math.pi) % (2 * math.pi) - math.pi
    assert np.degrees(np.max(np.abs(alpha[k + 1000:]))) < 3.0


def test_the_qube_swings_up_a_heavy_friction_rig_in_jacobi_order():
    """The QUBE preset's hardest of the 30 rig draws (docs/studies/robust.md): 9.8e-3 N.m of Coulomb friction
    (2 V of its motor), 0.087 V dead zone, mp x0.98, Lp x0.94, one sample of undeclared delay (a parallel
    master).  With 6 V to swing with the pump stalled 72 deg short; with the preset's 8 V it is caught at
    4.1 s (measured) and held."""
    p = PendulumParameters.preset("qube-servo2")
    mismatch = Mismatch.rig_like(p, noise_seed=1).replace(tau_coulomb=9.841e-3, V_deadzone=0.08698,
                                                         scales={"mp": 0.9839, "Lp": 0.9412})
    r = simulate(p, 6.0, controller=PendulumController(p), delay=1, mismatch=mismatch)
    k = int(np.argmax(r["mode"] == BALANCE))
    assert r["mode"][k] == BALANCE and r["time"][k] < 5.0
    assert np.all(r["mode"][k:] == BALANCE)
    assert np.max(np.abs(r["Vm"])) <= 10.0


def test_ten_samples_undeclared_are_never_caught():
    r = simulate(P, 8.0, controller=PendulumController(P), delay=10, mismatch=Mismatch.rig_like(P, noise_seed=1))
    assert np.all(r["mode"] == SWING_UP)


def test_snapshot_carries_the_pending_moves():
    c = PendulumController(P, Tuning(io_delay=4), start_mode=BALANCE)
    for k in range(100):
        c.step(0.001 * k, 0.03 * math.cos(k / 10), 0.1)
    snap = c.snapshot()
    assert len(snap["pending"]) == 4 and len(snap["sent"]) == 5
    a = [c.step(0.1, 0.01, 0.1).Vm for _ in range(30)]
    c.restore(snap)
    np.testing.assert_array_equal([c.step(0.1, 0.01, 0.1).Vm for _ in range(30)], a)


@pytest.mark.parametrize("value", [-1, 33, 1.5, "1", True])
def test_io_delay_must_be_whole_samples_in_range(value):
    with pytest.raises(ValueError, match=r"tuning field 'io_delay' must be a whole number of samples in 0\.\.32"):
        Tuning(io_delay=value)


class OtherLaw:
    """A balance law that is not the IHMPC (the hooks only)."""

    dt, u = 0.002, 0.0

    def reset(self): ...

    def hand_over(self, z, u): ...


def test_io_delay_needs_the_ihmpc_law():
    with pytest.raises(ValueError, match="io_delay = 1: only the IHMPC balance law accounts for a declared "
                                         "delay, not OtherLaw"):
        PendulumController(P, Tuning(io_delay=1), balance=OtherLaw())
