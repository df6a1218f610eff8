"""The C runtime (ihmpc_fmu/native/c) built with gcc, called through ctypes, against PendulumController."""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from cosim.closed_loop import simulate
from cosim.signals import square_wave
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.native.build import runtime_library
from ihmpc_fmu.native.design import HEADER, pack, write_design
from ihmpc_fmu.native.runtime import NativeController, NativeError, State, load_data, load_library
from ihmpc_fmu.outputs import BALANCE, FAULT, SWING_UP
from ihmpc_fmu.tuning import Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch, PendulumSimulator

P = PendulumParameters.preset("srv02-rotpen")


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    return load_library(runtime_library())


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    return write_design(tmp_path_factory.mktemp("design") / "ihmpc.dat", PendulumController(P))


def kicks(t: float) -> float:
    """A chapter-like 0.1 N.m, 20 ms kick at 10 s, then one that knocks the pendulum over at 13 s."""
    return 0.1 if 10.0 <= t < 10.02 else (1.0 if 13.0 <= t < 13.1 else 0.0)


@pytest.fixture(scope="module")
def measurements():
    """(theta, alpha, theta_ref) recorded from 16 s of the Python controller against the nonlinear plant
    with rig-like mismatch (quantized, noisy encoders): swing-up, catch at 2.24 s, a +-20 deg square wave
    from 4 s, a kick at 10 s, a fall at 13.08 s, swing-up and a second catch at 13.96 s; then 3 missing
    samples (input held), 200 good ones, and 8 missing (fault latched, ramp to 0 V)."""
    r = simulate(P, 16.0, theta_ref=square_wave(math.radians(20.0), 4.0, start=4.0), tau_d=kicks,
                 mismatch=Mismatch.rig_like(P))
    seq = np.column_stack([r["theta"], r["alpha"], r["theta_ref"]])
    last = seq[-1]
    nan = np.array([last[0], math.nan, last[2]])
    tail = [nan] * 3 + [last] * 200 + [nan] * 8 + [last] * 20
    return np.vstack([seq, tail])


def replay(ctrl, seq):
    keys = ("Vm", "mode", "cost", "qp_status", "qp_iterations")
    out = {k: np.zeros(len(seq)) for k in (*keys, "slacks")}
    out["slacks"] = np.zeros((len(seq), 5))
    for k, (theta, alpha, ref) in enumerate(seq):
        o = ctrl.step(theta, alpha, ref)
        for key in keys:
            out[key][k] = getattr(o, key)
        out["slacks"][k] = [*o.delta_y, *o.delta_un, *o.delta_i]
    return out


def test_replay_agrees_with_the_python_controller(lib, design, measurements):
    """The issue's criterion: equal mode at every sample and |Vm_C - Vm_py| <= 1e-6 V.  Measured: 0 V (bit
    for bit: the same DAQP active sets, the moves recomputed on them by fixed-order arithmetic), and the
    slacks, cost, qp_status and qp_iterations equal at every sample."""
    py = replay(PendulumController(P), measurements)
    c = replay(NativeController(lib, design), measurements)
    modes = py["mode"]
    assert set(np.unique(modes)) == {SWING_UP, BALANCE, FAULT}
    assert np.count_nonzero(np.diff(modes) != 0) == 4  # catch, fall, catch, fault
    np.testing.assert_array_equal(c["mode"], modes)
    assert np.max(np.abs(c["Vm"] - py["Vm"])) <= 1e-6
    np.testing.assert_allclose(c["slacks"], py["slacks"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c["cost"], py["cost"], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(c["qp_status"], py["qp_status"])
    assert set(np.unique(py["qp_status"])) == {-1, 0}  # no QP failed; -1: no QP this sample
    assert np.count_nonzero(py["qp_iterations"] > 1) > 200  # constrained samples are in it (277 at m = 20)
    np.testing.assert_array_equal(c["qp_iterations"], py["qp_iterations"])
    assert np.all(np.isfinite(c["Vm"])) and c["Vm"][-1] == 0.0  # ramped to 0 V in fault


def test_overrides_at_initialization_match_python_with_the_same_values(lib, design, measurements):
    """Per-sample values set over the data file's defaults (u and du limits, swing-up and catch settings)
    give what the Python controller built with them gives; the structural data stays."""
    swing = PendulumController(P).swing.replace(mu=40.0, catch_angle=math.radians(15.0), max_bad_samples=2)
    tuning = Tuning.preset().replace(du_max=0.8, u_min=-6.0, u_max=6.0)  # the design's, with the overrides
    py = replay(PendulumController(P, tuning, swing), measurements[:6000])
    c = replay(NativeController(lib, design, du_max=0.8, u_min=-6.0, u_max=6.0, mu=40.0,
                                catch_angle=math.radians(15.0), max_bad_samples=2), measurements[:6000])
    np.testing.assert_array_equal(c["mode"], py["mode"])
    assert np.max(np.abs(c["Vm"] - py["Vm"])) <= 1e-6
    assert np.max(np.abs(np.diff(c["Vm"]))) <= 0.8 + 1e-12 and np.max(np.abs(c["Vm"])) <= 6.0


def test_start_mode_balance_override(lib, design):
    py = PendulumController(P, start_mode=BALANCE)
    c = NativeController(lib, design, start_mode=BALANCE)
    for k in range(300):
        alpha = math.radians(2.0) * math.cos(k / 20)
        a, b = py.step(0.0, alpha, 0.1), c.step(0.0, alpha, 0.1)
        assert b.mode == a.mode == BALANCE and b.qp_status == 0 and abs(b.Vm - a.Vm) <= 1e-6


def test_state_copy_and_reset_repeat_a_run_bit_for_bit(lib, design, measurements):
    c = NativeController(lib, design)
    seq = measurements[:3000]
    first = replay(c, seq)
    c.reset()
    again = replay(c, seq)
    np.testing.assert_array_equal(again["Vm"], first["Vm"])
    c.reset()
    replay(c, seq[:1500])
    snap = c.get_state()
    saved = bytes(snap)
    tail = replay(c, seq[1500:])
    c.set_state(State.from_buffer_copy(saved))
    np.testing.assert_array_equal(replay(c, seq[1500:])["Vm"], tail["Vm"])
    np.testing.assert_array_equal(tail["Vm"], first["Vm"][1500:])


def test_infeasible_qp_takes_the_same_fallback_as_python(lib, design):
    """u starts at 0 V, below u_min = 3 V by more than du_max: the QP is infeasible (status 2 | 16) and
    both walk into the box at du_max a sample, with the same cost, then solve normally."""
    py = PendulumController(P, Tuning(u_min=3.0, u_max=4.0), start_mode=BALANCE)
    c = NativeController(lib, design, u_min=3.0, u_max=4.0, start_mode=BALANCE)
    outs = [(py.step(0.0, 0.01, 0.0), c.step(0.0, 0.01, 0.0)) for _ in range(6)]
    assert [b.qp_status for _, b in outs] == [18, 18, 0, 0, 0, 0]
    assert [b.Vm for _, b in outs] == [1.0, 2.0, 3.0, 3.0, 3.0, 3.0]
    for a, b in outs:
        assert (a.qp_status, a.Vm, a.cost) == (b.qp_status, b.Vm, b.cost)


def test_fault_messages_and_never_nan(lib, design):
    c = NativeController(lib, design, start_mode=BALANCE)
    for _ in range(50):
        c.step(0.0, math.radians(2.0), 0.0)
    held = [c.step(0.0, math.nan, 0.0) for _ in range(5)]
    assert all(o.mode == BALANCE and o.fault == 1 for o in held)
    latched = c.step(math.inf, 0.0, 0.0)
    assert latched.mode == FAULT and c.fault_message(latched.fault) == "too many bad measurements in a row"
    assert c.fault_message(1) == "non-finite measurement or set point: input held"
    assert all(math.isfinite(c.step(0.0, 0.0, math.nan).Vm) for _ in range(20))


@pytest.mark.parametrize("setting, value, message", [
    ("du_max", 0.0, "'du_max' = 0 must be a finite number > 0"),
    ("u_min", 13.0, "u_min (13 V) < u_max (12 V)"),
    ("catch_angle", 1.0, "catch_angle (1 rad) < fall_angle"),
    ("start_mode", 2, "'start_mode' = 2 must be 0"),
    ("velocity_cutoff", math.nan, "'velocity_cutoff' = nan"),
])
def test_bad_override_is_refused_naming_it(lib, design, setting, value, message):
    with pytest.raises(NativeError, match=message.replace("(", r"\(").replace(")", r"\)")):
        NativeController(lib, design, **{setting: value})


# ------------------------------------------------------------------ the data file as the C reader sees it
def reader_error(lib, image: bytes) -> str:
    with pytest.raises(NativeError) as e:
        load_data(lib, image=image)
    return str(e.value)


def test_reader_refuses_bad_files_with_a_clear_message(lib, design, tmp_path):
    good = design.read_bytes()
    lib.ihmpc_data_free(load_data(lib, image=good))
    assert reader_error(lib, good[:20]) == "truncated: 20 bytes, shorter than the 32-byte header"
    assert reader_error(lib, good[:-8]) == f"truncated: header says {len(good) - 32} body bytes, file has " \
                                           f"{len(good) - 40}"
    flipped = bytearray(good)
    flipped[-3] ^= 0x01
    assert reader_error(lib, bytes(flipped)) == "checksum mismatch: the file is corrupt"
    v2 = bytearray(good)
    v2[8:12] = (2).to_bytes(4, "little")
    assert reader_error(lib, bytes(v2)) == "unsupported version 2 (this runtime reads 1)"
    assert reader_error(lib, b"NOTADATA" + good[8:]) == "not an IHMPC design file (bad magic)"
    missing = tmp_path / "missing.dat"
    with pytest.raises(NativeError, match=f"cannot open design file '{missing}'"):
        NativeController(lib, missing)
    (tmp_path / "short.dat").write_bytes(good[:100])
    with pytest.raises(NativeError, match=r"design file '.*short.dat': truncated: header says"):
        NativeController(lib, tmp_path / "short.dat")


def test_runtime_refuses_data_without_an_entry_or_with_a_wrong_shape(lib, tmp_path):
    from ihmpc_fmu.native.design import design_arrays
    arrays = design_arrays(PendulumController(P, Tuning(m=9)))  # m = 9, no travel limit: 9 variables
    no_gain = {k: v for k, v in arrays.items() if k != "kf_correct"}
    (tmp_path / "a.dat").write_bytes(pack(no_gain))
    with pytest.raises(NativeError, match="design data has no entry 'kf_correct'"):
        NativeController(lib, tmp_path / "a.dat")
    bad_gate = dict(arrays, gate=arrays["gate"].copy())
    bad_gate["gate"][0, 2] = 0.0
    (tmp_path / "g.dat").write_bytes(pack(bad_gate))
    with pytest.raises(NativeError, match="design entry 'gate' value 2 = 0 is not a measurement bound"):
        NativeController(lib, tmp_path / "g.dat")
    arrays["qp_H"] = arrays["qp_H"][:, :8]
    (tmp_path / "b.dat").write_bytes(pack(arrays))
    with pytest.raises(NativeError, match="design entry 'qp_H' is 9x8, expected 9x9"):
        NativeController(lib, tmp_path / "b.dat")
    assert HEADER.size == 32 and ctypes.sizeof(State) > 0


def test_a_longer_horizon_agrees_bit_for_bit(lib, measurements, tmp_path):
    """m = 17: the products with 17 and more terms (moves, active sets of 16 rows and more) take
    rowsum_t's blocked branch, m = 9 never does; C and Python give the same Vm, cost and DAQP
    iterations at every sample."""
    ctrl = PendulumController(P, Tuning(m=17))
    design = write_design(tmp_path / "m17.dat", ctrl)
    seq = measurements[:4000]
    py, c = replay(ctrl, seq), replay(NativeController(lib, design), seq)
    assert np.count_nonzero(py["mode"] == BALANCE) > 2000
    np.testing.assert_array_equal(c["Vm"], py["Vm"])
    np.testing.assert_array_equal(c["cost"], py["cost"])
    np.testing.assert_array_equal(c["qp_iterations"], py["qp_iterations"])


# ------------------------------------------------------------------ glitches: the measurement gate in C
GLITCHES = ((1e308, None), (-1e308, None), (None, 1e308), (1e6, None), (None, -1e6), ("+10", None), (None, "+10"),
            (None, math.nan), (math.inf, None))


def with_glitch(row, glitch):
    theta, alpha = glitch
    row = row.copy()
    for i, v in enumerate((theta, alpha)):
        if v is not None:
            row[i] = row[i] + 10.0 if v == "+10" else v
    return row


def category(fault) -> int:
    """The Python fault text as the runtime's code (IHMPC_FAULT_*)."""
    if not fault:
        return 0
    if fault.startswith("too many"):
        return 2
    if fault.startswith("set point beyond"):
        return 4
    return 1 if fault.startswith("non-finite") else 3


def test_replay_with_glitches_agrees_with_python_bit_for_bit(lib, design, measurements):
    """Each glitch kind once in swing-up (from sample 300, 40 apart), once in balance (from 1500), then 6 in a
    row at 2400 (fault) and more in fault: C and Python agree bit for bit at every sample (Vm, mode, fault
    code); each glitch holds the input, and none alone faults."""
    seq = measurements[:2600].copy()
    single = [300 + 40 * i for i in range(len(GLITCHES))] + [1500 + 60 * i for i in range(len(GLITCHES))]
    for k, g in zip(single, GLITCHES * 2, strict=True):
        seq[k] = with_glitch(seq[k], g)
    burst = list(range(2400, 2406)) + [2450, 2500]
    for k, g in zip(burst, GLITCHES, strict=False):
        seq[k] = with_glitch(seq[k], g)
    py_ctrl, c = PendulumController(P), NativeController(lib, design)
    py, cc = replay(py_ctrl, seq), replay(c, seq)
    np.testing.assert_array_equal(cc["Vm"], py["Vm"])
    np.testing.assert_array_equal(cc["mode"], py["mode"])
    py_ctrl.reset()
    c.reset()
    faults = [(category(py_ctrl.step(*row).fault), c.step(*row).fault) for row in seq]
    assert [a for a, _ in faults] == [b for _, b in faults]
    assert {faults[k][0] for k in single} == {1, 3} and faults[2405][0] == 2
    modes = py["mode"]
    assert np.all(modes[:700] == SWING_UP) and np.all(modes[1000:2405] == BALANCE) and np.all(modes[2405:] == FAULT)
    assert cc["Vm"][-1] == 0.0 and np.all(np.isfinite(cc["Vm"]))
    assert all(cc["Vm"][k] == cc["Vm"][k - 1] for k in single)  # the input held on the glitch's sample


class ClosedLoop:
    """The runtime against the nonlinear plant (ideal encoders) from hanging, glitches injected into the
    readings; ``checkpoint`` / ``rewind`` repeat the run from a sample bit for bit."""

    def __init__(self, ctrl):
        self.ctrl, self.sim = ctrl, PendulumSimulator(P, x0=np.array([0.0, math.pi, 0.0, 0.0]), dt=0.002)
        self.meas = self.sim.measure()

    def run(self, n, glitches=None):
        Vm, mode = np.zeros(n), np.zeros(n, dtype=int)
        for k in range(n):
            row = np.array([*self.meas, 0.0])
            if glitches and k in glitches:
                row = with_glitch(row, glitches[k])
            o = self.ctrl.step(*row)
            Vm[k], mode[k] = o.Vm, o.mode
            self.meas = self.sim.step(o.Vm, 0.0)
        return Vm, mode

    def checkpoint(self):
        return bytes(self.ctrl.get_state()), self.sim.x.copy(), self.meas

    def rewind(self, cp):
        self.ctrl.set_state(State.from_buffer_copy(cp[0]))
        self.sim.x, self.meas = cp[1].copy(), cp[2]


def test_closed_loop_glitch_in_swing_up_or_balance_vm_returns_to_the_clean_run(lib, design):
    """The runtime in the loop, each glitch kind alone at sample 420 (swing-up) and 1020 (balance): the input
    held on its sample, no fault, and Vm within 0.05 V of the clean run's from the next sample on; after the
    swing-up glitch the pendulum is caught at the clean run's sample."""
    loop = ClosedLoop(NativeController(lib, design))
    loop.run(420)
    swing = loop.checkpoint()
    clean, clean_mode = loop.run(1000)
    loop.rewind(swing)
    Vm, mode = loop.run(1000, {0: GLITCHES[0]})
    caught = int(np.argmax(clean_mode == BALANCE))
    assert 100 < caught == int(np.argmax(mode == BALANCE)) < 600  # in swing-up at the glitch, caught at the same sample
    assert np.all(mode[caught:] == BALANCE) and np.max(np.abs(Vm[-100:] - clean[-100:])) < 1e-3
    loop.rewind(swing)
    loop.run(600)
    balance = loop.checkpoint()
    for cp, start in ((swing, 0), (balance, 600)):
        for g in GLITCHES:
            loop.rewind(cp)
            Vm, mode = loop.run(60, {0: g})
            assert Vm[0] == State.from_buffer_copy(cp[0]).u, g  # held
            assert np.all(mode == clean_mode[start:start + 60]) and np.all(np.isfinite(Vm))
            err = np.abs(Vm - clean[start:start + 60])
            assert err[1] <= 1.0 + 1e-9 and np.max(err[2:]) < 0.05, (start, g)  # one move, then the clean run


def test_declared_delay_replays_bit_for_bit(lib, tmp_path):
    """io_delay = 3 (pending moves in the filter and the QP's start, the catch and pump on the predicted
    state, the hand-over with the pending voltages): swing-up, catch and balance of a loop with 3 samples
    of real delay, then missing samples (input held, moves still pending); C and Python agree bit for bit."""
    tuning = Tuning(io_delay=3)
    r = simulate(P, 5.0, controller=PendulumController(P, tuning), delay=3, mismatch=Mismatch.rig_like(P),
                 theta_ref=square_wave(math.radians(10.0), 2.0, start=3.0))
    assert np.any(r["mode"] == BALANCE) and r["mode"][-1] == BALANCE
    seq = np.column_stack([r["theta"], r["alpha"], r["theta_ref"]])
    last = seq[-1]
    seq = np.vstack([seq, [np.array([last[0], math.nan, last[2]])] * 3 + [last] * 100])
    design = write_design(tmp_path / "delay.dat", PendulumController(P, tuning))
    py = replay(PendulumController(P, tuning), seq)
    c = replay(NativeController(lib, design), seq)
    np.testing.assert_array_equal(c["mode"], py["mode"])
    np.testing.assert_array_equal(c["Vm"], py["Vm"])
    np.testing.assert_array_equal(c["slacks"], py["slacks"])
    np.testing.assert_array_equal(c["qp_iterations"], py["qp_iterations"])


def test_design_data_io_delay_out_of_range_is_refused(lib, tmp_path):
    from ihmpc_fmu.native.design import design_arrays

    arrays = design_arrays(PendulumController(P))
    arrays["io_delay"] = np.array([[33.0]])
    path = tmp_path / "bad.dat"
    path.write_bytes(pack(arrays))
    with pytest.raises(NativeError, match=r"io_delay = 33 must be a whole number of samples in 0..32"):
        NativeController(lib, path)


def test_travel_limit_and_shaped_moves_agree_bit_for_bit(lib, tmp_path):
    """The arm-travel rows active (a 0.5 N.m pulse with theta_max = 60 deg), set-point steps shaped into moves
    and one beyond the travel clamped: C and Python give the same Vm, cost and DAQP iterations at every
    sample, and the same clamp (fault 4, its message)."""
    tuning = Tuning.preset().replace(theta_max=math.radians(60.0))
    ref = lambda t: 0.0 if t < 1.5 else (math.radians(40.0) if t < 3.0 else math.radians(75.0))  # noqa: E731
    r = simulate(P, 4.0, controller=PendulumController(P, tuning, start_mode=BALANCE), x0=(0.0, 0.0, 0.0, 0.0),
                 theta_ref=ref, tau_d=lambda t: 0.5 if 0.5 <= t < 0.52 else 0.0, mismatch=Mismatch.rig_like(P))
    seq = np.column_stack([r["theta"], r["alpha"], r["theta_ref"]])
    py_ctrl = PendulumController(P, tuning, start_mode=BALANCE)
    mpc = py_ctrl.mpc
    first_travel_row = mpc._nc - 2 * mpc._nt
    travel_active = 0
    for theta, alpha, theta_ref in seq[:1000]:  # the pulse: count the samples with a travel row active
        py_ctrl.step(theta, alpha, theta_ref)
        travel_active += bool(np.any(mpc._sense[first_travel_row:]))
    assert travel_active > 20
    py_full = PendulumController(P, tuning, start_mode=BALANCE)
    py = replay(py_full, seq)
    design = write_design(tmp_path / "travel.dat", PendulumController(P, tuning, start_mode=BALANCE))
    native = NativeController(lib, design)
    c = replay(native, seq)
    np.testing.assert_array_equal(c["Vm"], py["Vm"])
    np.testing.assert_array_equal(c["cost"], py["cost"])
    np.testing.assert_array_equal(c["qp_iterations"], py["qp_iterations"])
    assert native.step(seq[-1, 0], seq[-1, 1], math.radians(75.0)).fault == 4  # IHMPC_FAULT_CLAMPED
    assert native.fault_message(4) == "set point beyond theta_max (the arm's travel): clamped to it"
    assert py_full.step(seq[-1, 0], seq[-1, 1], math.radians(75.0)).fault == native.fault_message(4)


@pytest.mark.parametrize("entry, value, message", [
    ("travel", [[-1.0, 8.0]], "design entry 'travel' must be 1x2"),
    ("move", [[1.6, 2.0, 1.0, 4.0]], "design entry 'move' must be 1x4")])
def test_runtime_refuses_bad_travel_or_move_entries(lib, tmp_path, entry, value, message):
    from ihmpc_fmu.native.design import design_arrays
    arrays = design_arrays(PendulumController(P))
    arrays[entry] = np.array(value)
    (tmp_path / "bad.dat").write_bytes(pack(arrays))
    with pytest.raises(NativeError, match=message):
        NativeController(lib, tmp_path / "bad.dat")
