"""Python hosts exit cleanly after using IHMPCControllerPy.fmu (once: "corrupted double-linked list",
exit 134, in 12 of 50 runs; measured here 15 of 100 without the shim's exit handler, 0 of 100 with it;
the rate depends on the heap layout, so the second test makes the fault deterministic).

Cause: pythonfmu resets its global std::shared_ptr<PyState> from an ELF destructor, which glibc runs
(_dl_fini) after the shared_ptr's own static destructor (atexit list): the second reset reads the freed
control block.  The shim releases it first, from an exit handler registered after the library is loaded.
"""

from __future__ import annotations

import os
import subprocess
import sys

from support import C_HOST

RUNS, PARALLEL = 100, 4
KEEP_FREED = C_HOST / "keep_freed.c"

# fmpy's own logger (loggingOn) and FMU2Slave, as a user's script: plant and controller, a few steps
HOST = """
import sys
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
slaves = []
for unzipped in sys.argv[1:]:
    md = read_model_description(unzipped)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="x")
    fmu.instantiate(loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    slaves.append(fmu)
for k in range(5):
    for fmu in slaves:
        fmu.doStep(k * 0.002, 0.002)
for fmu in slaves:
    fmu.terminate()
    fmu.freeInstance()
print("done")
"""


def test_python_hosts_never_abort_at_exit(controller_unzipped, plant_unzipped):
    args = [sys.executable, "-c", HOST, str(plant_unzipped), str(controller_unzipped)]
    codes = []
    for start in range(0, RUNS, PARALLEL):
        procs = [subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for _ in range(min(PARALLEL, RUNS - start))]
        for p in procs:
            out, err = p.communicate(timeout=300)
            codes.append((p.returncode, out.strip().splitlines()[-1:] == ["done"], err.strip().splitlines()[-1:]))
    failed = [c for c in codes if c[0] != 0 or not c[1]]
    assert len(codes) == RUNS and not failed, f"{len(failed)} of {RUNS} runs failed: {failed[:5]}"


def test_no_use_of_freed_memory_at_exit(controller_unzipped, plant_unzipped, tmp_path):
    # deterministic: with freed C++ blocks kept and filled (keep_freed.c) the read of the freed
    # control block is a segfault in every run, not in one of seven
    from plant_fmu.build import find_compiler

    lib = tmp_path / "keep_freed.so"
    subprocess.run([find_compiler(), "-O2", "-fPIC", "-shared", "-o", str(lib), str(KEEP_FREED)], check=True)
    res = subprocess.run([sys.executable, "-c", HOST, str(plant_unzipped), str(controller_unzipped)],
                         env={**os.environ, "LD_PRELOAD": str(lib)}, capture_output=True, text=True, timeout=300)
    assert (res.returncode, res.stdout.split()[-1:]) == (0, ["done"]), res.stderr[-2000:]
