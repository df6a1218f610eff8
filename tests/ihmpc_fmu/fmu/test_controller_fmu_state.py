"""IHMPCControllerPy.fmu: a restored state is checked before it is taken (checksum and GUID of the
serialized bytes, outputs, the controller's fields); a refused one is fmi2Error naming the field and
changes nothing: the next doStep runs on from the instance's own state, as if it had never seen it."""

from __future__ import annotations

import json
import zlib

import pytest
from fmi_host import Instance, fails

H = 0.002


def run(inst, n):
    out = []
    for k in range(n):
        inst.set(theta=0.001 * k, alpha=0.05 - 0.002 * k, theta_ref=0.0)
        inst.step(H)
        out.append(inst.get("Vm", "mode", "qp_iterations"))
    return out


def split(blob: bytes) -> dict:
    return json.loads(bytes(blob).partition(b"\n")[2])


def signed(state: dict) -> bytes:
    payload = json.dumps(state).encode()
    return f"IHMPCControllerPy-state-1 {zlib.crc32(payload):08x}\n".encode() + payload


@pytest.fixture(scope="module")
def pair(controller_unzipped):
    a, b = (Instance(controller_unzipped).init(start_mode=1) for _ in range(2))
    run(a, 3)
    run(b, 3)
    yield a, b
    a.free()
    b.free()


def refused(pair, blob: bytes, named: str, at: str = "fmi2DeSerializeFMUstate"):
    inst, twin = pair
    good, t = inst.fmu.getFMUstate(), inst.t
    if at == "fmi2DeSerializeFMUstate":
        msg = fails(inst, inst.fmu.deSerializeFMUstate, blob)
    else:
        state = inst.fmu.deSerializeFMUstate(blob)
        msg = fails(inst, inst.fmu.setFMUstate, state)
        inst.fmu.freeFMUstate(state)
    assert f"{at}: state refused: " in msg and named in msg, msg
    after = run(inst, 20)  # the next doStep goes on from the state before: no error state
    assert after == run(twin, 20)
    inst.fmu.setFMUstate(good)  # and that state is still taken
    inst.fmu.freeFMUstate(good)
    inst.t = t
    assert run(inst, 20) == after


def test_the_bytes_carry_a_checksum(pair):
    inst, _ = pair
    state = inst.fmu.getFMUstate()
    blob = bytes(inst.fmu.serializeFMUstate(state))
    inst.fmu.freeFMUstate(state)
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x04
    refused(pair, bytes(flipped), "'checksum'")
    refused(pair, blob[: len(blob) // 2], "'checksum'")
    refused(pair, b"\x00 not a state", "'format'")


def _edit(pair, change):
    inst, _ = pair
    state = inst.fmu.getFMUstate()
    s = split(inst.fmu.serializeFMUstate(state))
    inst.fmu.freeFMUstate(state)
    change(s)
    return signed(s)


def _set(path, value):
    def change(s):
        d = s
        for key in path[:-1]:
            d = d[key]
        d[path[-1]] = value
    return change


@pytest.mark.parametrize("path, value, named", [
    (("Vm",), 1e9, "output 'Vm' = 1000000000.0 V is not the controller's held input"),
    (("mode",), 7, "output 'mode' = 7 is not a value the controller reports"),
    (("cost",), float("nan"), "output 'cost' = nan is not a finite number"),
    (("_guid",), "{another}", "'guid': saved by the FMU with GUID '{another}'"),
    (("_t",), float("inf"), "'_t' = inf s is not finite"),
    (("_ctrl", "mode"), 3, "output 'mode' = 1 is not the supervisor's (3)"),
    # a parameter of a restored state is held to its declared range, as a set one
    (("u_max",), float("nan"), "parameter 'u_max' = nan V is outside its allowed range [0, 24]"),
    (("u_max",), 100.0, "parameter 'u_max' = 100.0 V is outside its allowed range [0, 24]"),
    (("du_max",), 100.0, "parameter 'du_max' = 100.0 V is outside its allowed range (0, 24]"),
    (("fall_angle",), 4.0, "parameter 'fall_angle' = 4.0 rad is outside its allowed range (0, 3.14159)"),
])
def test_a_bad_field_is_refused_when_deserialized(pair, path, value, named):
    refused(pair, _edit(pair, _set(path, value)), named)


def test_a_forged_state_of_wide_limits_is_refused(pair):
    def wide(s):
        s["u_max"], s["u_min"], s["du_max"] = 100.0, -100.0, 100.0
    refused(pair, _edit(pair, wide), "parameter 'u_min' = -100.0 V is outside its allowed range [-24, 0]")


def test_a_payload_nested_too_deep_is_refused(pair):
    payload = b"[" * 100000 + b"]" * 100000
    blob = f"IHMPCControllerPy-state-1 {zlib.crc32(payload):08x}\n".encode() + payload
    refused(pair, blob, "'payload': not a JSON document (RecursionError")
    payload = b"{"
    blob = f"IHMPCControllerPy-state-1 {zlib.crc32(payload):08x}\n".encode() + payload
    refused(pair, blob, "'payload': not a JSON document (JSONDecodeError")


def _pending(value):
    def change(s):
        s["_ctrl"]["pending"] = value
    return change


@pytest.mark.parametrize("value, named", [
    ("abc", "'pending' = 'abc' is not a list"), (None, "'pending' = None is not a list"),
    (1e300, "'pending' = 1e+300 is not a list"), ([0.0] * 7, "'pending' has 7 moves, expected"),
    ([1e300], "pending"), ([float("nan")], "pending"),
])
def test_bad_pending_moves_are_refused_when_set(pair, value, named):
    refused(pair, _edit(pair, _pending(value)), named, at="fmi2SetFMUstate")


def _sense(first):
    """The warm start's first entries replaced (the rest inactive; None: every row active), whatever the
    design's row count."""
    def change(s):
        rows = len(s["_ctrl"]["qp_sense"])
        s["_ctrl"]["qp_sense"] = [1] * rows if first is None else first + [0] * (rows - len(first))
    return change


def _held(value):
    def change(s):
        s["Vm"] = s["_ctrl"]["u"] = value
    return change


@pytest.mark.parametrize("change, named", [
    (_held(1e6), "'u' = 1000000.0 V (the held input) is outside the limits [-12, 12] V"),
    (_set(("_ctrl", "vel"), [0.0, float("nan"), 0.0, 0.0]), "vel.theta_rate' = nan"),
    (_set(("_ctrl", "kf_x"), [float("nan")] + [0.0] * 8), "kf_x[0] = nan (Kalman estimate)"),
    (_sense([0, 0, 7]), "qp_sense[2] = 7 (QP warm start) is not a constraint state"),
    (_sense(None), " active rows, more than the "),
    (_set(("_ctrl", "bad"), -1), "'bad' = -1 (leaky count of bad samples) is not an integer in [0, 20]"),
    # a parameter the state changed without marking it set: the controller is made from it, so checked
    (_set(("m",), 5), "'qp_sense' (QP warm start) is not"),  # an m = 5 controller cannot take m = 20's warm start
])
def test_a_bad_controller_field_is_refused_when_set(pair, change, named):
    refused(pair, _edit(pair, change), named, at="fmi2SetFMUstate")


_FIRST_COPY_GONE = """
import shutil, sys, zipfile
sys.path.append(sys.argv[1])
from pathlib import Path
from fmi_host import Instance
fmu, tmp = sys.argv[2], Path(sys.argv[3])
first, second = tmp / "first", tmp / "second"
for d in (first, second):
    zipfile.ZipFile(fmu).extractall(d)
Instance(first).init(start_mode=1).free()  # the slave module is imported from here
shutil.rmtree(first)
inst = Instance(second).init(start_mode=1)
state = inst.fmu.getFMUstate()
restored = inst.fmu.deSerializeFMUstate(inst.fmu.serializeFMUstate(state))
inst.fmu.setFMUstate(restored)
print("restored")
"""


def test_a_state_is_restored_after_the_first_unzipped_copy_is_gone(controller_fmu, tmp_path):
    """The slave module is imported once per process, from the first copy of the FMU unzipped; a later
    copy's states are still recognized (their GUID) when that folder has been removed."""
    import subprocess
    import sys

    from support import TESTS

    r = subprocess.run([sys.executable, "-c", _FIRST_COPY_GONE, str(TESTS), str(controller_fmu), str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip().endswith("restored"), (r.stdout[-1500:], r.stderr[-1500:])
