"""Timing of IHMPC.solve() over a long closed loop (20 s = 10000 samples, +-20 deg square wave).

For each configuration the same closed loop (nonlinear SRV02 + ROTPEN plant, Kalman filter,
``Tuning()``) is run and every ``solve()`` is timed (``Solution.solve_time``, wall clock
inside solve, argument checks included).  Printed: p50 / p99 / max in microseconds, and for
each solver path (DAQP with no active constraint, DAQP with some, piqp) its share of the samples,
its timing and its iterations.  ``--check`` also solves every sample with piqp alone and prints
the largest move and relative cost differences (piqp's interior point is the less precise one).

    python benchmarks/bench_solve.py [--duration 20] [--mismatch] [--check] [--repeat N]

Run with ``OPENBLAS_NUM_THREADS=1`` on a quiet machine: the tails (p99, max) are set by the
scheduler as much as by the solver.  ``--repeat N`` runs each (deterministic) closed loop N
times with a fresh controller and keeps, per sample, the smallest time: that removes the
preemptions of a busy machine but not the solver's own tail (cold caches, long active-set runs).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from ihmpc_fmu import IHMPC, OPOM, KalmanFilter, Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch, PendulumSimulator


def closed_loop_times(p, tuning, duration, fast_path, mismatch=None, check=False):
    model = OPOM.from_parameters(p, tuning.dt)
    ctrl = IHMPC(model, tuning, fast_path=fast_path)
    ref_ctrl = IHMPC(model, tuning, fast_path=False) if check else None
    worst = worst_cost = 0.0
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
        x, y_sp = kf.correct(y), np.array([ref, 0.0])
        sol = ctrl.solve(x, u_prev, y_sp)
        if ref_ctrl is not None:
            ref_sol = ref_ctrl.solve(x, u_prev, y_sp)
            worst = max(worst, float(np.max(np.abs(sol.du - ref_sol.du))))
            worst_cost = max(worst_cost, (ref_sol.cost - sol.cost) / max(sol.cost, 1e-12))
        times[k], fast[k], iters[k], status[k] = sol.solve_time, sol.fast_path, sol.iterations, sol.status
        method[k] = sol.method
        u = u_prev + sol.du[0]
        y = sim.step(float(u[0]))
        kf.predict(sol.du[0])
        u_prev = u
    if check:
        print(f"  max |du(DAQP) - du(piqp alone)| over the run = {worst:.3g} V, max (J_piqp - J_DAQP) / J_DAQP = "
              f"{worst_cost:.3g}", flush=True)
    return times, fast, iters, status, method


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--mismatch", action="store_true", help="also run with the rig-like mismatch")
    ap.add_argument("--check", action="store_true", help="compare every DAQP move with piqp alone")
    ap.add_argument("--repeat", type=int, default=1, help="runs per case; per-sample minimum time")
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
        for fp, name in ((True, "DAQP, piqp on failure (default)"), (False, "piqp every sample")):
            t, fast, it, st, meth = closed_loop_times(p, Tuning(), args.duration, fp, mm, args.check and fp)
            for _ in range(args.repeat - 1):
                t = np.minimum(t, closed_loop_times(p, Tuning(), args.duration, fp, mm)[0])
            us = t * 1e6
            print(f"{label:9s} {name:30s} {t.size:7d} {np.percentile(us, 50):8.1f} {np.percentile(us, 99):8.1f} "
                  f"{us.max():8.1f} {int(np.count_nonzero(st)):9d}", flush=True)
            for mth in ("unconstrained", "active-set", "piqp"):
                w = meth == mth
                if w.any() and (fp or mth == "piqp"):
                    its = it[w]
                    print(f"{'':9s}   {mth + ' samples':28s} {w.sum():7d} {np.percentile(us[w], 50):8.1f} "
                          f"{np.percentile(us[w], 99):8.1f} {us[w].max():8.1f}   {100 * w.mean():5.1f} %  "
                          f"iterations p50/p99/max {int(np.median(its))}/{int(np.percentile(its, 99))}/"
                          f"{int(its.max())}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
