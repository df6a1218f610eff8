"""IHMPCController.fmu, native: a restored state (fmi2DeSerializeFMUstate, fmi2SetFMUstate) is checked
field by field before it is taken; a refused one is fmi2Error naming the field, the instance keeps its
state and goes on as if it had never seen it."""

from __future__ import annotations

import ctypes
import struct

import pytest
from fmi_host import STATE_HEADER, Instance, fails, resign_state, unzip

from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.native.fmu import build_native_fmu
from ihmpc_fmu.tuning import Tuning
from plant_fmu.parameters import PendulumParameters

H = 0.002


@pytest.fixture(scope="module")
def native_dir(native_fmu, tmp_path_factory):
    return unzip(native_fmu, tmp_path_factory.mktemp("native_state"))


@pytest.fixture(scope="module")
def at(state_fuzz_host):
    """Offsets of the controller's fields in a serialized state."""
    return {k.split(".", 1)[1]: v for k, v in state_fuzz_host["layout"].items() if k.startswith("controller.")}


def balancing(native_dir, steps=3):
    """An instance balancing (its QP's warm start in use) after ``steps`` samples."""
    inst = Instance(native_dir).init(start_mode=1)
    run(inst, steps)
    return inst


def run(inst, n):
    out = []
    for k in range(n):
        inst.set(theta=0.001 * k, alpha=0.05 - 0.002 * k, theta_ref=0.0)
        inst.step(H)
        out.append(inst.get("Vm", "mode", "qp_iterations", "cost"))
    return out


def saved(inst) -> bytes:
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    inst.fmu.freeFMUstate(state)
    return bytes(blob)


def edited(blob: bytes, offset: int, fmt: str, *values) -> bytes:
    b = bytearray(blob)
    struct.pack_into(fmt, b, offset, *values)
    return resign_state(bytes(b))


def refused(inst, twin, blob: bytes, field: str):
    """``blob`` is refused by fmi2DeSerializeFMUstate and, written over a state of ``inst``, by
    fmi2SetFMUstate, each naming ``field``; then ``inst`` runs on exactly as ``twin``, which never saw it."""
    msg = fails(inst, inst.fmu.deSerializeFMUstate, blob)
    assert "fmi2DeSerializeFMUstate: state refused" in msg and field in msg, msg
    state = inst.fmu.getFMUstate()
    good = saved(inst)
    ctypes.memmove(state, blob, min(len(blob), len(good)))  # a state pointer overwritten in memory
    msg = fails(inst, inst.fmu.setFMUstate, state)
    assert "fmi2SetFMUstate: state refused" in msg and field in msg and "keeps its state" in msg, msg
    inst.fmu.freeFMUstate(state)
    assert saved(inst) == good
    assert run(inst, 30) == run(twin, 30)
    return msg


@pytest.fixture
def pair(native_dir):
    a, b = balancing(native_dir), balancing(native_dir)
    yield a, b
    a.free()
    b.free()


def test_a_warm_start_with_codes_daqp_does_not_know_is_refused(pair, at):
    inst, twin = pair
    blob = saved(inst)
    mpc = PendulumController(PendulumParameters.preset(), Tuning.preset()).mpc  # the shipped build's QP
    rows, moves = mpc._nc, mpc._P.shape[0]
    assert struct.unpack_from(f"<{rows}i", blob, at["sense"]) != (0,) * rows  # the QP's warm start is in use
    msg = refused(inst, twin, edited(blob, at["sense"] + 4 * 2, "<i", 7), "'sense[2]' = 7")
    assert "not a constraint state of row 2" in msg
    refused(inst, twin, edited(blob, at["sense"], f"<{moves + 1}i", *([1] * (moves + 1))),
            f"{moves + 1} active rows, more than the ")
    refused(inst, twin, edited(blob, at["sense"] + 4 * rows, "<i", 1),
            f"'sense[{rows}]' = 1 (QP warm start): the QP has {rows} rows")


@pytest.mark.parametrize("field, fmt, value, named", [
    ("u", "<d", 1e6, "'u' = 1000000 V (the held input) is not finite within the limits [-12, 12] V"),
    ("Vm", "<d", 1e9, "output 'Vm' = 1000000000 is not the controller's last output"),
    ("last_Vm", "<d", 7.5, "'last.Vm' = 7.5 V differs from the held input u"),
    ("theta_rate", "<d", float("nan"), "'theta_rate' = nan rad/s (velocity estimator)"),
    ("alpha_rate", "<d", 1e300, "'alpha_rate' = 1.0000000000000001e+300 rad/s"),
    ("theta_last", "<d", float("inf"), "'theta_last' = inf rad"),
    ("x", "<d", float("nan"), "'x[0]' = nan (Kalman estimate) is not finite"),
    ("mode", "<i", 7, "'mode' = 7 is not a supervisor mode"),
    ("bad_samples", "<i", -1, "'bad_samples' = -1"),
    # the leaky count: at most 4 max_bad_samples (20) before a fault, else one bad sample would fault at once
    ("bad_samples", "<i", 21, "'bad_samples' = 21 (leaky count of bad samples) is not in [0, 4 max_bad_samples]"),
    ("gate_bad", "<i", 1, "'gate_bad' = 1 (bad samples in a row) exceeds the leaky count 'bad_samples' / 4"),
    ("theta_has_last", "<i", 2, "'theta_has_last' = 2 is not 0 or 1"),
    ("last_qp_status", "<i", 5, "'last.qp_status' = 5 is not a QP status code"),
    ("m", "<i", 5, f"'m' = 5: structural, this build has {Tuning().m}"),
    ("u_max", "<d", -20.0, "'u_max'"),
    ("u_max", "<d", 1e7, "'u_max'"),  # the limits a state carries are bounded too: no 1e6 V held input then
    ("du_max", "<d", 1e300, "'du_max'"),
    ("gate_theta", "<d", 1e3, "'gate_theta' = 1000"),  # the gate's reference within its range: no run of false jumps
])
def test_a_field_out_of_its_range_is_refused_by_name(pair, at, field, fmt, value, named):
    inst, twin = pair
    refused(inst, twin, edited(saved(inst), at[field], fmt, value), named)


def test_a_truncated_or_altered_state_is_refused_by_its_checksum(pair):
    inst, twin = pair
    blob = saved(inst)
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x10
    refused(inst, twin, bytes(flipped), "'checksum'")
    msg = fails(inst, inst.fmu.deSerializeFMUstate, blob[:-8])
    assert "state refused: 'size': expected" in msg and "truncated" in msg, msg
    assert run(inst, 10) == run(twin, 10)


def test_a_state_of_another_variant_is_refused(pair, tmp_path):
    inst, twin = pair
    variant = tmp_path / "m5"
    unzip(build_native_fmu(tmp_path, {"m": 5}), variant)
    other = balancing(variant)
    try:
        assert other.get("m") == [5] and inst.get("m") == [Tuning().m]
        refused(inst, twin, saved(other), "'guid': saved by the FMU with GUID")
        state = other.fmu.getFMUstate()  # the pointer of another instance, of the other variant
        msg = fails(inst, inst.fmu.setFMUstate, state)
        assert f"GUID '{other.md.guid}', this instance's is '{inst.md.guid}'" in msg, msg
        other.fmu.freeFMUstate(state)
        assert inst.get("m") == [Tuning().m] and run(inst, 10) == run(twin, 10)
    finally:
        other.free()


def test_a_state_with_other_settings_runs_with_them(native_dir):
    """A state moved to an instance with other limits brings its own: the runtime is made again."""
    narrow = Instance(native_dir).init(start_mode=1, u_min=-0.5, u_max=0.5)
    wide = Instance(native_dir).init(start_mode=1)
    run(narrow, 3)
    blob = saved(narrow)
    state = wide.fmu.deSerializeFMUstate(blob)
    wide.fmu.setFMUstate(state)
    wide.fmu.freeFMUstate(state)
    wide.t = narrow.t
    assert wide.get("u_max") == [0.5]
    got = run(wide, 40)
    assert got == run(narrow, 40) and max(abs(r[0]) for r in got) <= 0.5
    narrow.free()
    wide.free()


def test_the_header_is_what_tests_edit(native_dir):
    inst = balancing(native_dir)
    blob = saved(inst)
    assert blob[:4] == b"TSKF" and int.from_bytes(blob[4:8], "little") == len(blob) - STATE_HEADER
    assert inst.md.guid.encode() in blob[:STATE_HEADER]
    inst.free()


def test_a_baseline_laws_state_restores_and_a_forged_one_is_refused(pair, at, fmus, tmp_path):
    """The LQ-MPC's Kalman prediction (law_z) travels in the state and repeats the run; a non-finite or huge one
    is refused by name, and under the IHMPC (which has none) anything but 0 is."""
    from ihmpc_fmu.native.fmu import variant
    from ihmpc_fmu.native.runtime import State

    law_z = at["move_a"] + State.law_z.offset - State.move_a.offset
    inst, twin = pair
    refused(inst, twin, edited(saved(inst), law_z, "<d", 0.5), "'law_z[0]' = 0.5 is not 0 (the IHMPC")
    lq = tmp_path / "lqmpc"
    unzip(variant(fmus["dir"], {"balance": "lqmpc"}), lq)  # the variant cosim runs build (cached by design key)
    a, b = balancing(lq), balancing(lq)
    try:
        blob = saved(a)
        assert all(v != 0.0 for v in struct.unpack_from("<4d", blob, law_z))
        t0, first = a.t, run(a, 30)
        state = a.fmu.deSerializeFMUstate(blob)
        a.fmu.setFMUstate(state)
        a.fmu.freeFMUstate(state)
        a.t = t0
        assert run(a, 30) == first
        a.fmu.setFMUstate(state := b.fmu.getFMUstate())
        b.fmu.freeFMUstate(state)
        a.t = b.t
        refused(a, b, edited(saved(a), law_z + 8, "<d", float("nan")), "'law_z[1]' = nan (the balance law's")
        refused(a, b, edited(saved(a), law_z + 24, "<d", 1e12), "'law_z[3]' = 1000000000000")
    finally:
        a.free()
        b.free()
