"""Fuzz of the native FMUs' saved state (tests/c_host/state_fuzz.c, in a process of its own so that a
crash fails the test): altered, truncated and re-signed states of the controller and the plant given to
fmi2DeSerializeFMUstate / fmi2SetFMUstate, then fmi2DoStep."""

from __future__ import annotations

import os
import re
import subprocess

import pytest
from support import state_fuzz_args


@pytest.fixture(scope="module")
def fuzz(state_fuzz_host):
    return state_fuzz_host["exe"], state_fuzz_host["native"], state_fuzz_host["plant"]


@pytest.mark.parametrize("seed", [1, 20261222])
def test_no_altered_state_crashes_or_reaches_the_outputs(fuzz, seed):
    exe, native, plant = fuzz
    env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"}
    r = subprocess.run(state_fuzz_args(exe, native, plant, seed, 6000), capture_output=True, text=True, env=env,
                       timeout=600)
    # exit 0: every case was refused with a logged reason and the instance unchanged, or accepted with
    # five steps of finite outputs, the controller's Vm within its limits
    assert r.returncode == 0, (r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    m = re.search(r"controller refused (\d+) \(checksum (\d+)\) accepted (\d+); plant refused (\d+) \(checksum "
                  r"(\d+)\) accepted (\d+); (\d+) steps", r.stdout)
    assert m, r.stdout
    k_refused, k_checksum, k_accepted, p_refused, p_checksum, p_accepted, steps = map(int, m.groups())
    assert k_refused + k_accepted == p_refused + p_accepted == 3000
    # both ways are exercised: refusals (some by the checksum alone) and accepted states that ran
    assert min(k_checksum, p_checksum) > 300 and min(k_refused - k_checksum, p_refused - p_checksum) > 300
    assert min(k_accepted, p_accepted) > 100 and steps > 1000
