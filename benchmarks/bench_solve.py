"""Timing of IHMPC.solve() over a long closed loop (20 s = 10000 samples, +-20 deg square wave).

For each configuration the same closed loop (nonlinear SRV02 + ROTPEN plant, Kalman filter,
``Tuning()``) is run and every ``solve()`` is timed (``Solution.solve_time``, wall clock
inside solve, argument checks included).  Printed: p50 / p99 / max in microseconds, the share
of samples served by the unconstrained fast path, and the piqp iterations.

    python benchmarks/bench_solve.py [--duration 20] [--mismatch]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from ihmpc_fmu import IHMPC, OPOM, KalmanFilter, Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch, PendulumSimulator


def closed_loop_times(p, tuning, duration, fast_path, mismatch=None):
    model = OPOM.from_parameters(p, tuning.dt)
    ctrl = IHMPC(model, tuning, fast_path=fast_path)
    kf = KalmanFilter(model, tuning.Qk, tuning.Rk)
    sim = PendulumSimulator(p, x0=[0.0, math.radians(3.0), 0.0, 0.0], dt=tuning.dt, mismatch=mismatch)
    n = int(round(duration / tuning.dt))
    times, fast, iters, status = np.zeros(n), np.zeros(n, bool), np.zeros(n, int), np.zeros(n, int)
    method = np.empty(n, dtype=object)
    u_prev = np.zeros(1)
    y = sim.measure()
    amp = math.radians(20.0)
    for k in range(n):
        ref = amp if (k * tuning.dt) % 10.0 < 5.0 else -amp
        sol = ctrl.solve(kf.correct(y), u_prev, np.array([ref, 0.0]))
        times[k], fast[k], iters[k], status[k] = sol.solve_time, sol.fast_path, sol.iterations, sol.status
        method[k] = sol.method
        u = u_prev + sol.du[0]
        y = sim.step(float(u[0]))
        kf.predict(sol.du[0])
        u_prev = u
    return times, fast, iters, status, method


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--mismatch", action="store_true", help="also run with the rig-like mismatch")
    args = ap.parse_args(argv)
    p = PendulumParameters.preset("srv02-rotpen")
    cases = [("nominal", None)]
    if args.mismatch:
        cases.append(("mismatch", Mismatch.rig_like(p).replace(tau_coulomb=5e-3, V_deadzone=0.1,
                                                                scales={"Beq": 1.5})))
    # warm up imports / BLAS
    closed_loop_times(p, Tuning(), 0.2, True)
    print(f"{'plant':9s} {'solver path':30s} {'samples':>7s} {'p50 us':>8s} {'p99 us':>8s} {'max us':>8s} "
          f"{'status!=0':>9s}")
    for label, mm in cases:
        for fp, name in ((True, "fast paths + piqp (default)"), (False, "piqp every sample")):
            t, fast, it, st, meth = closed_loop_times(p, Tuning(), args.duration, fp, mm)
            us = t * 1e6
            print(f"{label:9s} {name:30s} {t.size:7d} {np.percentile(us, 50):8.1f} {np.percentile(us, 99):8.1f} "
                  f"{us.max():8.1f} {int(np.count_nonzero(st)):9d}", flush=True)
            for mth in ("unconstrained", "active-set", "piqp"):
                w = meth == mth
                if w.any() and (fp or mth == "piqp"):
                    its = it[w]
                    print(f"{'':9s}   {mth + ' samples':28s} {w.sum():7d} {np.percentile(us[w], 50):8.1f} "
                          f"{np.percentile(us[w], 99):8.1f} {us[w].max():8.1f}   iterations p50/max "
                          f"{int(np.median(its))}/{int(its.max())}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
