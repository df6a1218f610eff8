import math

import numpy as np
import pytest

from plant_fmu import PendulumParameters, model
from plant_fmu.model import Mismatch, PendulumSimulator

P = PendulumParameters.preset()


def eq1_as_printed(x, V, p):
    """Seed Eq. 1 exactly as the chapter prints it."""
    _, al, thd, ald = x
    a, b, c, d, e, f = p.a, p.b, p.c, p.d, p.e, p.f
    den = a * c - b**2 * math.cos(al) ** 2
    thdd = (-b * c * math.sin(al) * ald**2 + b * d * math.sin(al) * math.cos(al) - c * e * thd + c * f * V) / den
    aldd = (a * d * math.sin(al) - b**2 * math.sin(al) * math.cos(al) * ald**2 - b * e * math.cos(al) * thd
            + b * f * math.cos(al) * V) / den
    return np.array([thd, ald, thdd, aldd])


def test_derivatives_are_seed_eq1():
    rng = np.random.default_rng(1)
    for _ in range(200):
        x = rng.uniform([-3, -4, -10, -20], [3, 4, 10, 20])
        V = rng.uniform(-12, 12)
        np.testing.assert_allclose(model.derivatives(x, V, P), eq1_as_printed(x, V, P), rtol=1e-12, atol=1e-12)


def test_energy_conserved_without_damping_and_input():
    p = P.replace(Beq=0.0, km=1e-300)  # e = 0
    assert p.e < 1e-290
    x = np.array([0.0, math.pi - 1.0, 0.0, 0.0])
    e0 = model.energy(x, p)
    for _ in range(5000):  # 5 s
        x = model.rk4_step(x, 0.0, 0.0, 0.002, p, substeps=4)
    assert abs(model.energy(x, p) - e0) < 1e-9 * abs(e0) + 1e-12


def test_disturbance_torque_enters_the_pendulum_joint():
    x = np.zeros(4)
    dx = model.derivatives(x, 0.0, P, tau_d=1e-3)
    det = P.a * P.c - P.b**2
    assert dx[3] == pytest.approx(P.a * 1e-3 / det)
    assert dx[2] == pytest.approx(P.b * 1e-3 / det)


def test_coulomb_friction_holds_the_arm_below_breakaway():
    m = Mismatch(tau_coulomb=5e-3)
    V_small = 0.5 * m.tau_coulomb / P.f  # half the breakaway voltage
    sim = PendulumSimulator(P, x0=[0, math.pi, 0, 0], mismatch=m)
    for _ in range(500):
        sim.step(V_small)
    assert abs(sim.x[0]) < 1e-12 and abs(sim.x[2]) < 1e-12  # sin(pi) round-off only
    free = PendulumSimulator(P, x0=[0, math.pi, 0, 0])
    for _ in range(500):
        free.step(V_small)
    assert abs(free.x[0]) > 1e-3


def test_dead_zone():
    assert model.dead_zone(0.05, 0.1) == 0.0
    assert model.dead_zone(-0.3, 0.1) == pytest.approx(-0.2)
    assert model.dead_zone(2.0, 0.0) == 2.0


def test_quantization_and_noise():
    q = 2 * math.pi / 4096
    assert model.quantize(0.4 * q, 4096) == 0.0
    assert model.quantize(10.6 * q, 4096) == pytest.approx(11 * q)
    m = Mismatch.rig_like(P, noise_seed=3)
    sim = PendulumSimulator(P, x0=[0.1, 0.0, 0, 0], mismatch=m)
    readings = np.array([sim.measure() for _ in range(2000)])
    counts = readings / (2 * math.pi / 4096)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert len(np.unique(readings[:, 0])) > 1  # the noise moves the reading between counts


def test_scale_factors_change_the_plant():
    m = Mismatch(scales={"mp": 1.2})
    a = PendulumSimulator(P, x0=[0, 0.1, 0, 0], mismatch=m)
    b = PendulumSimulator(P.scaled(mp=1.2), x0=[0, 0.1, 0, 0])
    for _ in range(100):
        a.step(1.0)
        b.step(1.0)
    np.testing.assert_array_equal(a.x, b.x)


@pytest.mark.parametrize(
    "kwargs, name",
    [({"B_arm": -1.0}, "'B_arm'"), ({"counts_theta": -1}, "'counts_theta'"),
     ({"noise_alpha": float("nan")}, "'noise_alpha'"), ({"scales": {"mass": 2.0}}, "'mass_scale'"),
     ({"scales": {"mp": 0.0}}, "'mp_scale'")],
)
def test_bad_mismatch_names_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Mismatch(**kwargs)


def test_simulator_refuses_non_finite_input():
    sim = PendulumSimulator(P)
    with pytest.raises(ValueError, match="Vm=nan"):
        sim.step(float("nan"))
