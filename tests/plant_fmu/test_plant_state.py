"""RotaryPendulum.fmu: a restored state is checked field by field before it is taken; a refused one
(fmi2DeSerializeFMUstate, or fmi2SetFMUstate of a state overwritten in memory) is fmi2Error naming the
field, and the plant runs on exactly as a twin that never saw it."""

from __future__ import annotations

import ctypes
import struct

import pytest
from fmi_host import Instance, fails, resign_state, unzip

H = 0.002
START = dict(alpha0=0.3, noise_theta=1e-3, noise_alpha=1e-3, noise_seed=3, counts_alpha=4096)


@pytest.fixture(scope="module")
def plant_dir(plant_fmu, tmp_path_factory):
    return unzip(plant_fmu, tmp_path_factory.mktemp("plant_state"))


@pytest.fixture(scope="module")
def at(state_fuzz_host):
    return {k.split(".", 1)[1]: v for k, v in state_fuzz_host["layout"].items() if k.startswith("plant.")}


def run(p, n):
    out = []
    for k in range(n):
        p.set(Vm=0.5 * (k % 7 - 3))
        p.step(H)
        out.append(p.get("theta", "alpha", "theta_dot", "alpha_dot"))
    return out


def saved(p) -> bytes:
    s = p.fmu.getFMUstate()
    blob = bytes(p.fmu.serializeFMUstate(s))
    p.fmu.freeFMUstate(s)
    return blob


@pytest.fixture
def pair(plant_dir):
    a, b = (Instance(plant_dir).init(**START) for _ in range(2))
    run(a, 5)
    run(b, 5)
    yield a, b
    a.free()
    b.free()


def value_at(blob, offset, fmt):
    return struct.unpack_from(fmt, blob, offset)[0]


@pytest.mark.parametrize("field, fmt, change, named", [
    ("spare", "<d", lambda v: 20.0, "'spare' = 20 (noise generator) is not a normal deviate"),
    ("have_spare", "<i", lambda v: 2, "'have_spare' = 2 (noise generator) is not 0 or 1"),
    ("x", "<d", lambda v: 1e13, "'x[0] (theta)' = 1e+13 is not finite within 1e+12"),
    ("a", "<d", lambda v: 1.5 * v, "'a' = "),
    ("theta", "<d", lambda v: v + 1.0, "rad is not a measurement of the state's"),
    ("substeps", "<i", lambda v: 0, "parameter 'substeps' = 0"),
    ("Vm", "<d", lambda v: float("nan"), "'Vm' = nan V is not finite"),
])
def test_a_bad_field_is_refused_by_name_and_the_state_kept(pair, at, field, fmt, change, named):
    p, twin = pair
    good = saved(p)
    b = bytearray(good)
    struct.pack_into(fmt, b, at[field], change(value_at(good, at[field], fmt)))
    bad = resign_state(bytes(b))
    msg = fails(p, p.fmu.deSerializeFMUstate, bad)
    assert "fmi2DeSerializeFMUstate: state refused: " in msg and named in msg, msg
    state = p.fmu.getFMUstate()
    ctypes.memmove(state, bad, len(bad))
    msg = fails(p, p.fmu.setFMUstate, state)
    assert "fmi2SetFMUstate: state refused: " in msg and named in msg and "keeps its state" in msg, msg
    p.fmu.freeFMUstate(state)
    assert saved(p) == good and run(p, 50) == run(twin, 50)


def test_a_flipped_bit_is_refused_by_the_checksum(pair):
    p, twin = pair
    b = bytearray(saved(p))
    b[-20] ^= 1
    assert "state refused: 'checksum'" in fails(p, p.fmu.deSerializeFMUstate, bytes(b))
    assert run(p, 20) == run(twin, 20)
