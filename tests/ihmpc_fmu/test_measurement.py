"""Measurements a rig cannot produce are bad samples: the gate, and single glitches on the closed loop."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from ihmpc_fmu.blocks import balance_law, make_block
from ihmpc_fmu.controller import IHMPCBalance, PendulumController
from ihmpc_fmu.measurement import MeasurementBounds, MeasurementGate
from ihmpc_fmu.outputs import BALANCE, FAULT, SWING_UP
from ihmpc_fmu.tuning import Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import PendulumSimulator

P = PendulumParameters.preset("srv02-rotpen")
HANGING, NEAR_UPRIGHT = (0.0, math.pi, 0.0, 0.0), (0.0, 0.05, 0.0, 0.0)

#: (angle, value): the value replaces the angle's reading for one sample; "+10": a 10 rad jump
GLITCHES = {
    "theta 1e308": ("theta", 1e308), "theta -1e308": ("theta", -1e308), "alpha 1e308": ("alpha", 1e308),
    "alpha -1e308": ("alpha", -1e308), "theta 1e6": ("theta", 1e6), "alpha -1e6": ("alpha", -1e6),
    "theta +10 rad": ("theta", "+10"), "alpha +10 rad": ("alpha", "+10"), "alpha NaN": ("alpha", math.nan),
    "theta inf": ("theta", math.inf), "theta -inf": ("theta", -math.inf),
}


def glitched(theta: float, alpha: float, kind: str) -> tuple[float, float]:
    which, v = GLITCHES[kind]
    if v == "+10":
        return (theta + 10.0, alpha) if which == "theta" else (theta, alpha + 10.0)
    return (v, alpha) if which == "theta" else (theta, v)


class Loop:
    """The controller against the nonlinear plant (ideal encoders), one sample a ``run`` step, with glitches
    injected into the readings; ``checkpoint`` / ``rewind`` repeat a run from a sample bit for bit."""

    def __init__(self, ctrl, x0):
        self.ctrl, self.sim = ctrl, PendulumSimulator(P, x0=np.array(x0), dt=ctrl.dt)
        ctrl.reset()
        self.meas = self.sim.measure()

    def run(self, n: int, glitches: dict[int, str] | None = None) -> dict[str, np.ndarray]:
        rec = {"Vm": np.zeros(n), "mode": np.zeros(n, dtype=int), "fault": [""] * n, "alpha": np.zeros(n)}
        for k in range(n):
            theta, alpha = self.meas
            if glitches and k in glitches:
                theta, alpha = glitched(theta, alpha, glitches[k])
            out = self.ctrl.step(theta, alpha, 0.0)
            rec["Vm"][k], rec["mode"][k], rec["fault"][k] = out.Vm, out.mode, out.fault
            self.meas = self.sim.step(out.Vm, 0.0)
            rec["alpha"][k] = self.sim.x[1]
        return rec

    def checkpoint(self):
        return self.ctrl.snapshot(), copy.deepcopy(self.sim.x), self.meas

    def rewind(self, cp):
        snap, x, meas = cp
        self.ctrl.restore(copy.deepcopy(snap))
        self.sim.x, self.meas = copy.deepcopy(x), meas


def upright_error(alpha: np.ndarray) -> np.ndarray:
    return np.abs((alpha + math.pi) % (2 * math.pi) - math.pi)


# ------------------------------------------------------------------------------------------ the bounds
def test_bounds_follow_from_the_parameters():
    """SRV02 at 2 ms, 12 V: the pendulum falling from upright turns at sqrt(4 d / c) = 13.2 rad/s, the arm's
    no-load speed is f 12 / e = 21.1 rad/s; times the margin 4 and dt, plus 2 counts of 4096."""
    b = MeasurementBounds.for_controller(P, 0.002, -12.0, 12.0)
    count = 2 * math.pi / 4096
    assert b.alpha_move == pytest.approx(4 * math.sqrt(4 * P.d / P.c) * 0.002) == pytest.approx(0.1058, abs=1e-4)
    assert b.theta_move == pytest.approx(4 * P.f * 12.0 / P.e * 0.002) == pytest.approx(0.1688, abs=1e-4)
    assert (b.theta_quantum, b.alpha_quantum) == (2 * count, 2 * count)
    assert (b.theta_max, b.alpha_max) == (20 * math.pi, 2000 * math.pi)
    # the amplifier caps the voltage: infinite controller limits still give a finite arm bound
    assert MeasurementBounds.for_controller(P, 0.002, -math.inf, math.inf).theta_move == b.theta_move
    with pytest.raises(ValueError, match="measurement bound 'alpha_move' = 0 rad must be > 0"):
        MeasurementBounds(1.0, 1.0, 1.0, 0)
    with pytest.raises(ValueError, match="max_bad_samples = -1 must be an integer >= 0"):
        make_block("lqmpc", P, max_bad_samples=-1)


def test_the_jump_bound_is_against_the_last_good_sample_and_grows_with_the_bad_ones():
    b = MeasurementBounds(theta_max=10.0, alpha_max=100.0, theta_move=0.1, alpha_move=0.1)
    g = MeasurementGate(b)
    assert g.check(0.0, 0.0, 0.0) == ""
    assert g.check(0.09, 0.0, 0.0) == ""  # one sample's move
    assert g.check(0.2, 0.0, 0.0) == "implausible measurement: theta moved +0.11 rad in 1 sample(s), more than 0.1 rad"
    assert g.check(0.35, 0.0, 0.0).startswith("implausible measurement: theta moved +0.26 rad in 2 sample")
    assert g.bad == 2
    assert g.check(0.35, 0.0, 0.0) == ""  # 3 sample times after 0.09: 0.26 <= 0.3, a genuine reading
    assert g.check(0.35, 0.1, 0.0) == ""  # and the reference again: one sample's move
    assert g.check(0.35, 0.0, 11.0) == "implausible measurement: theta_ref = 11 rad, beyond +-10 rad"
    assert g.check(0.35, -100.5, 0.0) == "implausible measurement: alpha = -100.5 rad, beyond +-100 rad"
    assert g.check(0.35, math.nan, 0.0) == "non-finite measurement or set point"
    # the leaky count: 4 a bad sample, -1 a good one: 4, 8, 7, 6, 10, 14, 18
    assert g.bad == 3 and g.snapshot() == ((0.35, 0.1), 3, 18)
    with pytest.raises(ValueError, match=r"'gate.good\[0\]' = nan rad \(the gate's last good sample\) is not finite"):
        g.restore(([math.nan, 0.0], 0, 0))
    with pytest.raises(ValueError, match="beyond the plausible range"):  # it would make every reading a jump
        g.restore(([11.0, 0.0], 0, 0))
    with pytest.raises(ValueError, match=r"must be \(last good sample, bad samples in a row, fault count\)"):
        g.restore("garbage")
    assert g.snapshot() == ((0.35, 0.1), 3, 18)  # a refused state changes nothing


# ------------------------------------------------------------------------------------------ closed loop
START = 420  # the swing-up checkpoint, samples from hanging


@pytest.fixture(scope="module")
def swing_run():
    """The IHMPC controller swinging up from hanging (caught at sample 733) and balancing: the clean run and
    checkpoints at sample 420 (swing-up), 600 samples later (balance), and in fault (6 NaN readings in balance)."""
    loop = Loop(PendulumController(P), HANGING)
    before = loop.run(START)
    cp_swing = loop.checkpoint()
    clean = loop.run(600)
    catch = START + int(np.argmax(clean["mode"] == BALANCE))
    loop.rewind(cp_swing)
    loop.run(600)
    cp_balance = loop.checkpoint()
    clean_balance = loop.run(100)
    loop.rewind(cp_balance)
    faulted = loop.run(8, dict.fromkeys(range(6), "alpha NaN"))
    cp_fault = loop.checkpoint()
    clean_fault = loop.run(60)
    assert np.all(before["mode"] == SWING_UP) and START + 60 < catch < START + 600 and faulted["mode"][5] == FAULT
    return dict(loop=loop, catch=catch, swing=(cp_swing, clean), balance=(cp_balance, clean_balance),
                fault=(cp_fault, clean_fault))


@pytest.mark.parametrize("kind", GLITCHES)
def test_one_glitch_in_swing_up_or_balance_is_a_held_sample_and_vm_returns_to_the_clean_run(swing_run, kind):
    """Each glitch holds the input for its sample (no fault) and Vm then follows the clean run; measured
    |Vm - Vm_clean|: 0.049 V (swing-up) and 3e-5 V (balance) on the glitch's own sample, at most 0.014 V
    and 4e-4 V from the next sample on, 0.002 V and 3e-5 V after 50 samples."""
    loop = swing_run["loop"]
    for mode, window in (("swing", 60), ("balance", 60)):
        cp, clean = swing_run[mode]
        loop.rewind(cp)
        r = loop.run(window, {0: kind})
        assert r["Vm"][0] == cp[0]["u"], "the input is held on the glitch's sample"
        assert r["fault"][0].endswith("input held") and r["mode"][0] == clean["mode"][0]
        assert np.all(r["mode"] == clean["mode"][:window]) and FAULT not in r["mode"]
        err = np.abs(r["Vm"] - clean["Vm"][:window])
        assert np.all(np.isfinite(r["Vm"])) and np.max(np.abs(r["Vm"])) <= 12.0
        # the next sample is within one move of the clean run's (a held sample in a fast pump), then within 0.05 V
        assert err[1] <= 1.0 + 1e-9 and np.max(err[2:]) < 0.05, (mode, err.max())


def test_after_a_glitch_in_swing_up_the_pendulum_is_caught_at_the_same_sample_and_balanced(swing_run):
    loop, catch = swing_run["loop"], swing_run["catch"]
    cp, _ = swing_run["swing"]
    loop.rewind(cp)
    clean = loop.run(1200)
    loop.rewind(cp)
    r = loop.run(1200, {0: "theta 1e308"})
    assert START + int(np.argmax(r["mode"] == BALANCE)) == catch
    assert np.all(r["mode"][catch - START:] == BALANCE)
    assert np.max(upright_error(r["alpha"][-100:])) < math.radians(2.0)
    assert np.max(np.abs(r["Vm"][-100:] - clean["Vm"][-100:])) < 1e-3


@pytest.mark.parametrize("kind", ["theta 1e308", "alpha -1e6", "theta +10 rad", "theta inf"])
def test_a_glitch_in_fault_changes_nothing(swing_run, kind):
    loop = swing_run["loop"]
    cp, clean = swing_run["fault"]
    loop.rewind(cp)
    r = loop.run(60, {0: kind, 30: kind})
    np.testing.assert_array_equal(r["Vm"], clean["Vm"])
    assert np.all(r["mode"] == FAULT) and clean["Vm"][-1] == 0.0
    assert r["fault"][0].startswith("too many bad measurements (implausible measurement") or \
        kind == "theta inf"


@pytest.mark.parametrize("kind", GLITCHES)
def test_max_bad_samples_plus_one_glitches_in_a_row_fault_and_ramp_to_0_v(swing_run, kind):
    loop = swing_run["loop"]
    cp, clean = swing_run["balance"]
    loop.rewind(cp)
    r = loop.run(25, dict.fromkeys(range(6), kind))
    assert np.all(r["mode"][:5] == BALANCE) and np.all(r["Vm"][:5] == cp[0]["u"])
    assert np.all(r["mode"][5:] == FAULT) and r["fault"][5].startswith("too many bad measurements")
    steps = np.abs(np.diff(r["Vm"][4:]))
    assert np.max(steps) <= 1.0 + 1e-12 and r["Vm"][-1] == 0.0


# ------------------------------------------------------------------------------------------ every law
LAWS = {
    "lqmpc in the controller": lambda: PendulumController(P, start_mode=BALANCE,
                                                          balance=balance_law("lqmpc", P, Tuning())),
    "lqr in the controller": lambda: PendulumController(P, start_mode=BALANCE, balance=balance_law("lqr", P, Tuning())),
    "ihmpc law alone": lambda: IHMPCBalance(P, Tuning()),
    "lqmpc alone": lambda: make_block("lqmpc", P),
    "lqr alone": lambda: make_block("lqr", P),
}


@pytest.mark.parametrize("law", LAWS)
def test_every_balance_law_holds_a_glitch_and_faults_on_too_many(law):
    """Started near upright, 300 samples of balance; one glitch of six kinds at sample 300 (Vm back within
    0.05 V of the clean run within 50 samples, no fault), then 6 in a row: fault, 0 V."""
    loop = Loop(LAWS[law](), NEAR_UPRIGHT)
    loop.run(300)
    cp = loop.checkpoint()
    clean = loop.run(60)
    for kind in ("theta 1e308", "alpha -1e6", "theta +10 rad", "alpha +10 rad", "alpha NaN", "theta -inf"):
        loop.rewind(cp)
        r = loop.run(60, {0: kind})
        assert r["Vm"][0] == cp[0]["u"], kind  # held
        assert "input held" in r["fault"][0] and FAULT not in r["mode"], kind
        err = np.abs(r["Vm"] - clean["Vm"])
        assert np.all(np.isfinite(r["Vm"])) and np.max(err[50:]) < 0.05, (kind, err.max())
    loop.rewind(cp)
    r = loop.run(30, dict.fromkeys(range(6), "alpha 1e308"))
    assert np.all(r["mode"][:5] == BALANCE) and np.all(r["mode"][5:] == FAULT)
    assert r["Vm"][-1] == 0.0 and np.all(np.isfinite(r["Vm"]))
    assert np.max(upright_error(r["alpha"][:5])) < 0.2


# ------------------------------------------------------------------------------------------ bad-sample patterns
def every(period: int, kind: str, n: int, first: int = 0) -> dict[int, str]:
    """One bad sample of ``kind`` every ``period`` samples from ``first`` on, ``n`` samples."""
    return dict.fromkeys(range(first, n, period), kind)


PATTERN_LAWS = {
    "ihmpc in the controller": lambda: PendulumController(P, start_mode=BALANCE),
    "lqmpc in the controller": LAWS["lqmpc in the controller"],
    "ihmpc law alone": LAWS["ihmpc law alone"],
    "lqmpc alone": LAWS["lqmpc alone"],
}


@pytest.mark.parametrize("kind", ["alpha NaN", "theta 1e308"])
@pytest.mark.parametrize("law", PATTERN_LAWS)
def test_every_other_sample_bad_faults_at_the_13th_and_ramps_to_0_v(law, kind):
    """The leaky count (4 a bad sample, -1 a good one, fault above 4 x 5): with every other sample bad the
    count is 4, 3, 7, 6, ..., 19, 18, 22 and the fault latches on the 13th sample of the pattern; the input
    (|Vm| <= 12 V) then ramps to 0 V within du_max = 1 V a sample: 0 V by the 25th sample."""
    loop = Loop(PATTERN_LAWS[law](), NEAR_UPRIGHT)
    loop.run(300)
    r = loop.run(60, every(2, kind, 60))
    latched = int(np.argmax(r["mode"] == FAULT))
    assert latched == 12 and np.all(r["mode"][:12] == BALANCE) and np.all(r["mode"][12:] == FAULT), r["mode"]
    assert r["fault"][12].startswith("too many bad measurements (")
    assert np.max(np.abs(np.diff(r["Vm"][11:]))) <= 1.0 + 1e-12
    assert np.all(r["Vm"][24:] == 0.0) and np.all(np.isfinite(r["Vm"]))


@pytest.mark.parametrize("law", ["lqr in the controller", "lqr alone"])
def test_every_other_sample_bad_faults_the_lqr_at_0_v(law):
    loop = Loop(LAWS[law](), NEAR_UPRIGHT)
    loop.run(300)
    r = loop.run(40, every(2, "alpha NaN", 40))
    assert int(np.argmax(r["mode"] == FAULT)) == 12 and np.all(r["mode"][12:] == FAULT)
    assert np.all(r["Vm"][12:] == 0.0)


@pytest.mark.parametrize("law", PATTERN_LAWS)
def test_one_bad_sample_in_five_never_faults_one_in_four_does(law):
    """A bad sample adds 4 and the 4 good ones after it take the 4 off: one in five (or one in ten) never
    faults; one in four leaves 1 a period: the k-th bad sample brings the count to 4 + k, the 18th (sample
    68) to 21 > 20, the fault; the balance holds meanwhile (|alpha| < 0.1 rad)."""
    loop = Loop(PATTERN_LAWS[law](), NEAR_UPRIGHT)
    loop.run(300)
    cp = loop.checkpoint()
    for period in (10, 5):
        loop.rewind(cp)
        r = loop.run(1000, every(period, "alpha NaN", 1000))
        assert FAULT not in r["mode"] and np.max(upright_error(r["alpha"])) < 0.1, (period, law)
    loop.rewind(cp)
    r = loop.run(100, every(4, "alpha NaN", 100))
    assert int(np.argmax(r["mode"] == FAULT)) == 68 and np.all(r["mode"][68:] == FAULT)


def test_the_leaky_count_faults_a_solid_run_at_max_bad_samples_plus_one_from_a_clean_count():
    from ihmpc_fmu.measurement import BAD_COUNT_MAX, leaky_count, too_many_bad

    for max_bad in (0, 1, 5, 17):
        count, n = 0, 0
        while not too_many_bad(count, max_bad):
            count, n = leaky_count(count, True), n + 1
        assert n == max_bad + 1
    assert leaky_count(0, False) == 0 and leaky_count(BAD_COUNT_MAX - 1, True) == BAD_COUNT_MAX
    with pytest.raises(ValueError, match=r"max_bad_samples = 1000001 must be an integer >= 0 \(at most 1000000\)"):
        make_block("lqmpc", P, max_bad_samples=1_000_001)


def test_a_restored_count_is_checked_against_its_bounds():
    """The supervisor's leaky count: at most 4 x max_bad_samples before the fault, 4 more in fault; the gate's
    fault count at least 4 x its bad samples in a row (each added 4); a refused state changes nothing."""
    c = PendulumController(P, start_mode=BALANCE)
    for _ in range(20):
        c.step(0.0, 0.01, 0.0)
    snap = copy.deepcopy(c.snapshot())
    c.restore(dict(snap, bad=20))  # the bound itself
    with pytest.raises(ValueError, match=r"'bad' = 21 \(leaky count of bad samples\) is not an integer in \[0, 20\]"):
        c.restore(dict(snap, bad=21))
    c.restore(dict(snap, bad=24, mode=FAULT))
    with pytest.raises(ValueError, match=r"'bad' = 25 .* in \[0, 24\]"):
        c.restore(dict(snap, bad=25, mode=FAULT))
    with pytest.raises(ValueError, match=r"'gate.bad' = 3 \(bad samples in a row\) exceeds the leaky count 'bad' = 11"):
        c.restore(dict(snap, bad=11, gate=(snap["gate"][0], 3, 12)))
    with pytest.raises(ValueError, match=r"'gate.fault_count' = 11 \(leaky fault count: at least 4 x the bad"):
        c.restore(dict(snap, bad=12, gate=(snap["gate"][0], 3, 11)))
    with pytest.raises(ValueError, match=r"'gate.fault_count' = True"):
        c.restore(dict(snap, gate=(snap["gate"][0], 0, True)))
    c.restore(dict(snap, bad=12, gate=(snap["gate"][0], 3, 12)))
    assert c.supervisor.bad_samples == 12 and c.gate.snapshot()[1:] == (3, 12)


@pytest.mark.parametrize("start, x0", [(SWING_UP, HANGING), (BALANCE, NEAR_UPRIGHT)])
@pytest.mark.parametrize("kind", ["theta +10 rad", "alpha +10 rad"])
def test_a_glitch_as_the_first_sample_after_reset_latches_the_fault_within_du_max_of_0_v(start, x0, kind):
    """The first sample has no reference: a glitch within the plausible range becomes it, the genuine readings
    after it are jumps (the bound grows by one move a sample, 10 rad is 60 of them) and the fault latches on
    the 6th; the voltage never leaves du_max = 1 V of 0 V (one move, then held, then ramped) and is 0 V on
    the 7th sample (a latched fault needs a reset, the safe side)."""
    loop = Loop(PendulumController(P, start_mode=start), x0)
    r = loop.run(40, {0: kind})
    assert FAULT not in r["mode"][:6] and np.all(r["mode"][6:] == FAULT), r["mode"]  # alpha + 10: a fall
    assert np.max(np.abs(r["Vm"])) <= 1.0 + 1e-12 and np.all(r["Vm"][7:] == 0.0)
    assert all(f.endswith("input held") for f in r["fault"][1:6])
