"""Where the Python controller FMU's step goes: estimator, QP, the rest, and the FMU's own overhead.

1. Our master runs the scenario with the Python controller FMU (``IHMPCControllerPy.fmu``): its doStep
   time each sample and the measurements it was given (``theta alpha theta_ref``, recorded).
2. The controller that FMU builds from the scenario's parameters (``ihmpc_fmu.fmu.interface.make_controller``,
   the FMU's own mapping) steps through the same measurements in-process, each part timed by
   ``PendulumController.step(..., timings=)``: estimator (Kalman correct + predict), QP (``IHMPC.solve``)
   and the rest (supervisor, velocity filters).  Its voltage must equal the FMU's (the same code: the
   FMU carries this tree's ``ihmpc_fmu``; rebuild it after a change): printed as max |Vm - Vm_FMU|.
3. FMU overhead = doStep - the in-process step, sample by sample (pythonfmu's call into Python).

    python benchmarks/bench_controller_step.py [--scenario paper] [--duration S] [--fmu-dir build]
                                               [--set controller.m=12 ...] [--json FILE]

Times in us (mean / p50 / p99 / max); run with ``OPENBLAS_NUM_THREADS=1`` on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from cosim import scenario as scenario_mod
from cosim.bench.engines import stats_us
from cosim.master import build_master
from cosim.runner import resolve_fmus
from ihmpc_fmu.fmu.interface import make_controller, parameter_table

RECORDED = ("theta", "alpha", "theta_ref", "Vm", "mode")


def fmu_run(scn, fmu_dir: str) -> dict[str, np.ndarray]:
    """The scenario through our master with the Python controller FMU: recorded columns and doStep (s)."""
    paths = resolve_fmus(scn, fmu_dir, auto_build=True, controller="python")
    res = build_master(scn, paths).run(scn.duration)
    if res.error is not None:
        raise SystemExit(f"bench_controller_step: the run failed: {res.error}")
    missing = [c for c in RECORDED if c not in res]
    if missing:
        raise SystemExit(f"bench_controller_step: scenario {scn.name!r} does not record {', '.join(missing)}")
    n = min(res.n_rows, len(res.step_times["controller"]))
    return {c: np.asarray(res[c][:n]) for c in RECORDED} | {"doStep": np.asarray(res.step_times["controller"][:n])}


def controller_for(scn):
    """The controller the FMU builds from the scenario's controller parameters (the FMU's mapping)."""
    table = {name: start for name, _type, start, _unit, _desc in parameter_table()}
    given = {k: p.value for k, p in scn.instances["controller"].parameters.items() if k in table}
    return make_controller({**table, **given}, set(given))


def replay(ctrl, run: dict[str, np.ndarray]) -> dict:
    """Step ``ctrl`` through the recorded measurements; per-sample times (s), voltage, balance flag."""
    n = len(run["theta"])
    out = {k: np.zeros(n) for k in ("step", "estimator", "qp", "Vm")}
    out["balance"], out["unconstrained"] = np.zeros(n, bool), np.zeros(n, bool)
    parts: dict = {}
    clock = time.perf_counter
    for k in range(n):
        t0 = clock()
        o = ctrl.step(float(run["theta"][k]), float(run["alpha"][k]), float(run["theta_ref"][k]), timings=parts)
        out["step"][k] = clock() - t0
        out["estimator"][k], out["qp"][k], out["Vm"][k] = parts["estimator"], parts["qp"], o.Vm
        out["balance"][k], out["unconstrained"][k] = o.mode == 1, o.mode == 1 and o.qp_iterations == 0
    return out


def breakdown(run, rep) -> dict:
    bal = rep["balance"]
    overhead = run["doStep"] - rep["step"]
    return {
        "samples": int(bal.size), "balance_samples": int(bal.sum()),
        "unconstrained_samples": int(rep["unconstrained"].sum()),
        "vm_max_abs_diff_vs_fmu": float(np.max(np.abs(rep["Vm"] - run["Vm"]))) if bal.size else None,
        "fmu_doStep": stats_us(run["doStep"]), "fmu_doStep_balance": stats_us(run["doStep"][bal]),
        "step_inprocess": stats_us(rep["step"]), "step_inprocess_balance": stats_us(rep["step"][bal]),
        "estimator_balance": stats_us(rep["estimator"][bal]), "qp_balance": stats_us(rep["qp"][bal]),
        "rest_balance": stats_us((rep["step"] - rep["estimator"] - rep["qp"])[bal]),
        "fmu_overhead": {"median_us": float(np.median(overhead) * 1e6), "mean_us": float(np.mean(overhead) * 1e6)},
    }


def format_breakdown(c: dict) -> str:
    lines = [f"{'per step (us)':<40} {'mean':>8} {'p50':>8} {'p99':>8} {'max':>9}"]
    rows = [("controller FMU doStep (all samples)", "fmu_doStep"), ("controller FMU doStep (balance)",
                                                                    "fmu_doStep_balance"),
            ("PendulumController.step in-process", "step_inprocess"), ("  in balance", "step_inprocess_balance"),
            ("    estimator (Kalman correct+predict)", "estimator_balance"), ("    QP (IHMPC.solve)", "qp_balance"),
            ("    rest (supervisor, filters)", "rest_balance")]
    for label, key in rows:
        st = c[key]
        if st:
            lines.append(f"{label:<40} {st['mean_us']:8.1f} {st['p50_us']:8.1f} {st['p99_us']:8.1f} "
                         f"{st['max_us']:9.1f}")
    oh = c["fmu_overhead"]
    lines.append(f"{'FMU overhead (doStep - in-process)':<40} {oh['mean_us']:8.1f} {oh['median_us']:8.1f}"
                 "   (mean, median)")
    lines.append(f"{c['samples']} samples, {c['balance_samples']} in balance ({c['unconstrained_samples']} solved "
                 f"by the unconstrained optimum); in-process Vm vs FMU max |diff| {c['vm_max_abs_diff_vs_fmu']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--duration", type=float, help="simulated s (default: the scenario's)")
    ap.add_argument("--fmu-dir", default="build")
    ap.add_argument("--set", action="append", default=[], metavar="INSTANCE.NAME=VALUE")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args(argv)
    ov = args.set + ([f"scenario.duration={args.duration!r}"] if args.duration is not None else [])
    scn = scenario_mod.load(args.scenario, ov)
    run = fmu_run(scn, args.fmu_dir)
    c = breakdown(run, replay(controller_for(scn), run))
    print(format_breakdown(c))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(c, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
