"""The design data file written for the native runtime (ihmpc_fmu/native/design.py)."""

from __future__ import annotations

import numpy as np
import pytest

from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.native.design import (
    DIM_FIELDS,
    PARAMETER_FIELDS,
    design_arrays,
    pack,
    read_design,
    unpack,
    write_design,
)
from ihmpc_fmu.tuning import Tuning
from plant_fmu import PendulumParameters

P = PendulumParameters.preset("srv02-rotpen")


def test_file_round_trips_every_constant_exactly(tmp_path):
    ctrl = PendulumController(P, Tuning(m=7))
    path = write_design(tmp_path / "d.dat", ctrl)
    back = read_design(path)
    arrays = design_arrays(ctrl)
    assert list(back) == list(arrays)
    for name, a in arrays.items():
        np.testing.assert_array_equal(back[name], a)
    dims = dict(zip(DIM_FIELDS, back["dims"][0].astype(int), strict=True))
    assert dims == {"nx": 9, "ny": 2, "nu": 1, "m": 7, "nst": 4, "nun": 2, "ni": 1, "nc": 13, "horizon": 36}
    np.testing.assert_array_equal(back["qp_H"], ctrl.mpc._P)
    np.testing.assert_array_equal(back["kf_correct"][:, :9], ctrl.kf._IKC)
    np.testing.assert_array_equal(back["Qbar"], ctrl.mpc.Qbar)
    assert back["limits"][0].tolist() == [-12.0, 12.0, 1.0]
    np.testing.assert_array_equal(back["tuning_Sun"], np.diag([1e6, 1e8]))  # what it was made from
    np.testing.assert_array_equal(back["tuning_Qk"], Tuning().Qk)
    assert back["model_params"][0].tolist() == [getattr(P, f) for f in PARAMETER_FIELDS]


def test_bad_images_are_refused_naming_the_cause():
    blob = pack(design_arrays(PendulumController(P)))
    with pytest.raises(ValueError, match="shorter than the 32-byte header"):
        unpack(blob[:10])
    with pytest.raises(ValueError, match="truncated: header says"):
        unpack(blob[:-1])
    bad = bytearray(blob)
    bad[100] ^= 0xFF
    with pytest.raises(ValueError, match="checksum mismatch"):
        unpack(bytes(bad))
    bad = bytearray(blob)
    bad[8] = 7
    with pytest.raises(ValueError, match="unsupported version 7"):
        unpack(bytes(bad))


def test_only_the_slacked_pendulum_design_is_exported():
    with pytest.raises(ValueError, match="slacked"):
        design_arrays(PendulumController(P, terminal="hard"))
