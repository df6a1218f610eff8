"""RotaryPendulum.fmu: doStep cost through fmpy, and accuracy against the number of RK4 substeps.

    python benchmarks/bench_plant.py [--steps 20000] [--out DIR]

Cost: wall time of setReal(Vm) + doStep + getReal(6 outputs) per 2 ms step, median and p99 over
``--steps`` steps (fmpy's ctypes calls dominate; the C model itself is a few microseconds).
Accuracy: max |angle error| over 3 s against seed Eq. 1 by scipy DOP853 (rtol = atol = 1e-12),
inputs held per step, for a big swing from hanging, a fall from near upright and a held voltage.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import tempfile
import time

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from scipy.integrate import solve_ivp

from plant_fmu import PendulumParameters
from plant_fmu.build import VR, build_fmu
from plant_fmu.model import derivatives

H = 0.002
OUTPUTS = ("theta", "alpha", "theta_true", "alpha_true", "theta_dot", "alpha_dot")
P = PendulumParameters.preset()
CASES = {
    "swing": ((0.0, math.pi - 2.0, 0.0, 0.0), lambda t: 0.0 * t),
    "fall": ((0.0, 0.05, 0.0, 0.0), lambda t: 0.0 * t),
    "voltage": ((0.0, math.pi, 0.0, 0.0), lambda t: 3.0 * np.sin(2 * np.pi * 1.5 * t)),
}


def open_plant(fmu, unzipped, md, **params):
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="RotaryPendulum",
                  instanceName="bench")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    for k, v in params.items():
        if k == "substeps":
            s.setInteger([VR[k]], [int(v)])
        else:
            s.setReal([VR[k]], [float(v)])
    s.exitInitializationMode()
    return s


def reference(x0, Vm):
    x = np.asarray(x0, dtype=float)
    out = []
    for v in Vm:
        sol = solve_ivp(lambda t, y, v=v: derivatives(y, v, P), (0.0, H), x, method="DOP853",
                        rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        out.append(x[:2])
    return np.array(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--out", default=None, help="build directory (default: a temporary one)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        fmu = str(build_fmu(args.out or pathlib.Path(tmp)))
        md = read_model_description(fmu)
        unzipped = extract(fmu)

        print(f"doStep cost through fmpy ({args.steps} steps of 2 ms, setReal + doStep + getReal)")
        print(f"{'substeps':>8} {'median us':>10} {'p99 us':>8}")
        for ns in (1, 4, 16):
            s = open_plant(fmu, unzipped, md, alpha0=math.pi - 1.0, substeps=ns)
            vr_in, vr_out = [VR["Vm"]], [VR[n] for n in OUTPUTS]
            dt = np.empty(args.steps)
            t = 0.0
            for k in range(args.steps):
                t0 = time.perf_counter()
                s.setReal(vr_in, [math.sin(0.001 * k)])
                s.doStep(t, H)
                s.getReal(vr_out)
                dt[k] = time.perf_counter() - t0
                t += H
            s.terminate()
            s.freeInstance()
            print(f"{ns:8d} {np.median(dt) * 1e6:10.1f} {np.percentile(dt, 99) * 1e6:8.1f}")

        n = int(round(3.0 / H))
        refs = {}
        for name, (x0, u) in CASES.items():
            Vm = u(np.arange(n) * H)
            refs[name] = (x0, Vm, reference(x0, Vm))
        print("\nmax |angle error| (rad) over 3 s against DOP853 (rtol = atol = 1e-12)")
        print(f"{'substeps':>8} " + " ".join(f"{c:>10}" for c in CASES))
        for ns in (1, 2, 4, 8, 16):
            errs = []
            for x0, Vm, ref in refs.values():
                s = open_plant(fmu, unzipped, md, theta0=x0[0], alpha0=x0[1], substeps=ns)
                got = []
                for k, v in enumerate(Vm):
                    s.setReal([VR["Vm"]], [v])
                    s.doStep(k * H, H)
                    got.append(s.getReal([VR["theta_true"], VR["alpha_true"]]))
                s.terminate()
                s.freeInstance()
                errs.append(np.max(np.abs(np.array(got) - ref)))
            print(f"{ns:8d} " + " ".join(f"{e:10.2e}" for e in errs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
