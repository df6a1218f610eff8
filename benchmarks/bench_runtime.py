"""Timing of the native runtime (ihmpc_fmu/native/c) over a replay of the Python controller's closed loop.

The runtime is built with gcc, the replayed measurements are recorded from the Python controller against
the nonlinear plant with rig-like mismatch (swing-up, catch, +-20 deg square wave, kicks: the replay of
tests/test_native_runtime.py, ``--duration`` s).  Printed per quantity, over every sample and over the
balance samples: p50 / p99 / max in microseconds.  Times inside C are CLOCK_MONOTONIC: the whole step,
the QP (vector update, DAQP, moves on its active set, slacks, cost) and daqp_solve alone; "ctypes call" is
the step timed from Python, its overhead the difference.  ``--repeat N`` keeps the per-sample minimum of N
passes (removes preemption by other processes).  Also printed: max |Vm_C - Vm_py| over the replay.

    python benchmarks/bench_runtime.py [--duration 16] [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.closed_loop import simulate
from cosim.signals import square_wave
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.native.build import runtime_library
from ihmpc_fmu.native.design import write_design
from ihmpc_fmu.native.runtime import NativeController, load_library
from ihmpc_fmu.outputs import BALANCE
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch


def kicks(t: float) -> float:
    return 0.1 if 10.0 <= t < 10.02 else (1.0 if 13.0 <= t < 13.1 else 0.0)


def record(p, duration):
    r = simulate(p, duration, theta_ref=square_wave(math.radians(20.0), 4.0, start=4.0), tau_d=kicks,
                 mismatch=Mismatch.rig_like(p))
    return np.column_stack([r["theta"], r["alpha"], r["theta_ref"]])


def native_pass(ctrl, seq):
    n = len(seq)
    t = {k: np.zeros(n) for k in ("step", "solve", "daqp", "call")}
    vm, mode = np.zeros(n), np.zeros(n, int)
    ctrl.reset()
    clock = time.perf_counter
    for k, (theta, alpha, ref) in enumerate(seq):
        t0 = clock()
        o = ctrl.step(theta, alpha, ref)
        t["call"][k] = clock() - t0
        t["step"][k], t["solve"][k], t["daqp"][k] = o.step_time, o.solve_time, o.daqp_time
        vm[k], mode[k] = o.Vm, o.mode
    return t, vm, mode


def timed_passes(ctrl, seq, repeat):
    """(times, Vm, mode) of ``repeat`` passes after a warm-up, each time the per-sample minimum"""
    native_pass(ctrl, seq[:500])
    t, vm, mode = native_pass(ctrl, seq)
    for _ in range(repeat - 1):
        t = {k: np.minimum(v, native_pass(ctrl, seq)[0][k]) for k, v in t.items()}
    return t, vm, mode


def python_pass(p, seq):
    ctrl, n = PendulumController(p), len(seq)
    t, vm = np.zeros(n), np.zeros(n)
    clock = time.perf_counter
    for k, (theta, alpha, ref) in enumerate(seq):
        t0 = clock()
        vm[k] = ctrl.step(theta, alpha, ref).Vm
        t[k] = clock() - t0
    return t, vm


def row(label, us):
    return f"{label:44s} {us.size:7d} {np.percentile(us, 50):8.2f} {np.percentile(us, 99):8.2f} {us.max():9.2f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=16.0)
    ap.add_argument("--repeat", type=int, default=1, help="passes; per-sample minimum time")
    args = ap.parse_args(argv)
    p = PendulumParameters.preset("srv02-rotpen")
    with tempfile.TemporaryDirectory() as tmp:
        design = write_design(Path(tmp) / "ihmpc.dat", PendulumController(p))
        ctrl = NativeController(load_library(runtime_library()), design)
        probed = NativeController(load_library(runtime_library(timed=True)), design)
        seq = record(p, args.duration)
        t, vm, mode = timed_passes(ctrl, seq, args.repeat)
        t["daqp"] = timed_passes(probed, seq, args.repeat)[0]["daqp"]
        tp, vm_py = python_pass(p, seq)
        for _ in range(args.repeat - 1):
            tp = np.minimum(tp, python_pass(p, seq)[0])
    bal = mode == BALANCE
    print(f"replay: {len(seq)} samples, {bal.sum()} in balance; max |Vm_C - Vm_py| = "
          f"{np.max(np.abs(vm - vm_py)):.3g} V; {args.repeat} pass(es), per-sample minimum")
    print(f"{'quantity (us)':44s} {'samples':>7s} {'p50':>8s} {'p99':>8s} {'max':>9s}")
    overhead = t["call"] - t["step"]
    for label, v, w in (("C step, every sample (inside C)", t["step"], slice(None)),
                        ("C step, balance samples (inside C)", t["step"], bal),
                        ("C QP: update + DAQP + active-set moves", t["solve"], bal),
                        ("C daqp_solve alone", t["daqp"], bal),
                        ("ctypes call, every sample (from Python)", t["call"], slice(None)),
                        ("ctypes overhead (call - step)", overhead, slice(None)),
                        ("Python PendulumController.step, every", tp, slice(None)),
                        ("Python PendulumController.step, balance", tp, bal)):
        print(row(label, 1e6 * v[w]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
