"""Data-only variants of IHMPCController.fmu: one binary per platform serves every design; a variant
is that binary with its own modelDescription.xml, design data and start-value table (GUID and start
values, fmukit.starts), checked by the binary at instantiation."""

from __future__ import annotations

import zipfile

import pytest
from fmi_host import Instance, unzip
from fmpy import read_model_description

from fmukit import build as kit
from fmukit.starts import read_start_data, start_data
from ihmpc_fmu.native import fmu as native

BINARY = "binaries/linux64/IHMPCController.so"


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """(the shipped design, a variant with m = 12 and R = 0.2), both unzipped."""
    d = tmp_path_factory.mktemp("variants")
    shipped = native.build_native_fmu(d / "shipped")
    variant = native.build_native_fmu(d / "m12", {"m": 12, "R": 0.2})
    return unzip(shipped, d / "a"), unzip(variant, d / "b")


def test_a_variant_is_assembled_without_compiling(tmp_path, monkeypatch):
    native.binaries()  # the binary, compiled once per version of its sources

    def no_compiler(cmd, what):
        raise AssertionError(f"compiled {what}: {cmd}")

    monkeypatch.setattr(kit, "_run", no_compiler)
    monkeypatch.setattr(kit, "find_compiler", lambda cxx=False: (_ for _ in ()).throw(kit.BuildError("no cc")))
    a = native.build_native_fmu(tmp_path / "a", {"m": 9})
    b = native.build_native_fmu(tmp_path / "b", {"m": 14, "tuning": "paper"})
    with zipfile.ZipFile(a) as za, zipfile.ZipFile(b) as zb:
        assert za.read(BINARY) == zb.read(BINARY)
        assert za.read("resources/ihmpc_design.bin") != zb.read("resources/ihmpc_design.bin")
        guid, rows = read_start_data(za.read(f"resources/{native.START_FILE}"))
        assert guid == read_model_description(str(a)).guid
        assert dict((n, v) for n, _t, v in rows)["m"] == 9.0


def test_each_variant_runs_its_own_design_from_the_one_binary(pair):
    shipped, variant = pair
    assert (shipped / BINARY).read_bytes() == (variant / BINARY).read_bytes()
    a, b = Instance(shipped).init(start_mode=1), Instance(variant).init(start_mode=1)
    assert a.get("m", "R") != b.get("m", "R") and b.get("m", "R") == [12, 0.2]
    outs = []
    for inst in (a, b):
        inst.set(theta=0.0, alpha=0.05, theta_ref=0.0)
        inst.step(float(inst.md.defaultExperiment.stepSize))
        outs.append(inst.get("Vm", "cost"))
        inst.free()
    assert outs[0] != outs[1]  # another m and R: another QP, another move


def test_a_mismatched_guid_is_an_error_naming_both(pair):
    shipped, variant = pair
    right = read_model_description(str(variant)).guid
    wrong = read_model_description(str(shipped)).guid
    with pytest.raises(RuntimeError) as e:
        Instance(variant, guid=wrong)
    assert f"GUID '{wrong}' does not match this FMU's '{right}' (of its resources)" in str(e.value)


def test_a_start_table_of_another_model_is_refused(pair, tmp_path):
    _shipped, variant = pair
    d = unzip(native.build_native_fmu(tmp_path / "x", {"m": 6}), tmp_path / "x-unzipped")
    table = native._binary_table()
    guid = read_model_description(str(d)).guid
    start = d / "resources" / native.START_FILE
    start.write_bytes(start_data(table[:-1], guid))
    with pytest.raises(RuntimeError) as e:
        Instance(d, guid=guid)  # the explicit path: a NULL instance raises with the log
    assert f"resources/{native.START_FILE} has {len(table) - 1} variables, this binary's table {len(table)}" \
        in str(e.value)
    swapped = [table[1], table[0], *table[2:]]
    start.write_bytes(start_data(swapped, guid))
    with pytest.raises(RuntimeError) as e:
        Instance(d, guid=guid)  # the explicit path: a NULL instance raises with the log
    assert f"variable 0 is '{table[1].name}' (Real) there, '{table[0].name}' in this binary" in str(e.value)
    start.write_bytes(start_data(table, guid)[:-3])
    with pytest.raises(RuntimeError) as e:
        Instance(d, guid=guid)  # the explicit path: a NULL instance raises with the log
    assert "is truncated or has trailing bytes" in str(e.value)
