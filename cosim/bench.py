"""``cosim bench``: our master against libcosim and fmpy.ssp on the same FMUs, and where the time goes.

What is timed (each engine in its own fresh process, pinned to one CPU, with the controller FMU's
Python imports - numpy, scipy, piqp, python-control - done before the clock starts, so that no
engine pays them; a cold first load of the controller FMU costs about a second more):

``ours``          our master (``cosim.master``, no file writing) on the scenario as it is: its
                  time signals (square-wave set point, disturbance pulses), Gauss-Seidel order.
                  ``rtf`` = simulated s / wall s of the stepping loop; ``rtf_total`` includes
                  loading and initializing the FMUs.
``ours_lean``     the same with only ``theta alpha theta_ref Vm mode`` recorded (what a sweep needs):
                  fewer outputs of the Python controller to read each step.
``ours_ssp``      our master on the system the SSP can express (``cosim.ssp.ssp_equivalent``:
                  every time signal constant at its start value, Jacobi order).  This is the like-
                  for-like reference of the two engines below.
``libcosim``      libcosimpy (Open Simulation Platform's C++ engine) running the SSP written by
                  ``cosim ssp`` (``CosimExecution.from_ssp_file`` + ``simulate_until``), in a process
                  with :func:`cosim.ssp.python_fmu_host_env` (libpython preloaded, site-packages on
                  PYTHONPATH: what a C/C++ host needs for the pythonfmu controller).
``fmpy_ssp``      ``fmpy.ssp.simulation.simulate_ssp`` on the same SSP (parameters from its bindings).

``ratio_vs_libcosim`` and ``ratio_vs_fmpy_ssp`` are their wall time over ``ours_ssp``'s, each from
opening the FMUs to the end of the run.

The controller step is broken down by replaying the measurements recorded in the ``ours`` run
through ``ihmpc_fmu.PendulumController.step`` in-process (the same code the FMU runs, built
from the same parameters; the voltage must match the FMU's): estimator (Kalman correct +
predict), QP (``IHMPC.solve``: fast path or piqp) and the rest (supervisor, velocity filters);
the FMU overhead is the FMU's doStep minus that in-process step, sample by sample.  The QPs of
the balance samples are then solved again by piqp (dense and sparse) and by the other QP solvers
installed (clarabel, osqp) to compare their time and answer.

``bench.json``: ``rtf``, ``rtf_total``, ``rtf_lean_record``, ``ratio_vs_libcosim``,
``ratio_vs_fmpy_ssp``, ``controller_step_p99_us`` (the controller FMU's doStep p99 in the ``ours``
run), ``master_overhead_per_step_us`` (loop time a step minus the mean doSteps), ``engines``,
``controller``, ``plant``, ``qp_solvers``, ``targets`` and ``notes``.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .errors import UserError

TARGETS = {  # name: (comparison, value) - goals of the project, not tests
    "rtf": (">=", 100.0),
    "controller_step_p50_us": ("<=", 10.0),
    "controller_step_p99_us": ("<=", 25.0),
    "ratio_vs_libcosim": (">=", 2.0),
    "ratio_vs_fmpy_ssp": (">=", 1.0),
}
BALANCE_MIN = 0.9  # an engine that balanced less of the comparison run than this makes no ratio
_PRELOAD = ("numpy", "scipy", "scipy.linalg", "piqp", "control")  # the controller FMU's imports
_SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _pct(x, q):
    x = np.asarray(x, dtype=float)
    return float(np.percentile(x, q)) if x.size else None


def _stats_us(x) -> dict:
    x = np.asarray(x, dtype=float) * 1e6
    if not x.size:
        return {}
    return {"mean_us": float(np.mean(x)), "p50_us": _pct(x, 50), "p99_us": _pct(x, 99), "max_us": float(np.max(x)),
            "n": int(x.size)}


# ---------------------------------------------------------------- child processes
def _pin(cpu: int | None) -> None:
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass


def _load_scenario(spec, ssp_equiv: bool):
    from . import scenario as scenario_mod
    from .ssp import ssp_equivalent

    scn = scenario_mod.load(spec["scenario"], spec["overrides"])
    if ssp_equiv:
        scn = ssp_equivalent(scn)
    return scn


LEAN_RECORD = ("theta", "alpha", "theta_ref", "Vm", "mode")


def _child_ours(spec, ssp_equiv: bool, lean: bool = False) -> dict:
    from .master import build_master

    scn = _load_scenario(spec, ssp_equiv)
    if lean:  # record only what a study needs: fewer controller outputs to read each step
        scn.record = {c: r for c, r in scn.record.items() if c in LEAN_RECORD}
    paths = {n: Path(p) for n, p in spec["fmus"].items()}
    t0 = time.perf_counter()
    master = build_master(scn, paths)
    res = master.run(scn.duration)
    total = time.perf_counter() - t0
    if res.error is not None:
        raise RuntimeError(f"our master failed: {res.error}")
    out = {"engine": "ours_ssp" if ssp_equiv else ("ours_lean" if lean else "ours"), "order": res.order,
           "recorded": len(scn.record),
           "recorded_controller_outputs": sum(1 for r in scn.record.values() if r.startswith("controller.")),
           "sim_time": res.sim_time,
           "total_s": total, "loop_s": res.loop_time, "setup_s": total - res.loop_time,
           "rtf": res.sim_time / res.loop_time, "rtf_total": res.sim_time / total,
           "steps": int(res.n_rows),
           "controller_doStep": _stats_us(res.step_times.get("controller", [])),
           "plant_doStep": _stats_us(res.step_times.get("plant", [])),
           "final": {c: float(res[c][-1]) for c in ("theta_true", "alpha_true") if c in res},
           "balance_fraction": float(np.mean(res["mode"] == 1)) if "mode" in res and res.n_rows else None}
    if not ssp_equiv and not lean and spec.get("record_npz"):
        cols = {c: res[c] for c in ("theta", "alpha", "theta_ref", "Vm", "mode") if c in res}
        np.savez(spec["record_npz"], doStep=res.step_times["controller"], **cols)
    return out


def _child_libcosim(spec) -> dict:
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver

    stop_ns = int(round(spec["duration"] * 1e9))
    t0 = time.perf_counter()
    ex = CosimExecution.from_ssp_file(str(Path(spec["ssp"]).resolve()))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    n_steps = int(round(spec["duration"] / spec["step"]))
    series = CosimObserver.create_time_series(buffer_size=n_steps + 10)  # the controller's mode, every step
    ex.add_observer(series)
    mode_ref = None
    for info in ex.slave_infos():
        if info.name.decode() == "controller":
            for v in ex.slave_variables(info.index):
                if v.name.decode() == "mode" and v.type == CosimVariableType.INTEGER.value:
                    mode_ref = (info.index, v.reference)
                    series.start_time_series(info.index, v.reference, CosimVariableType.INTEGER)
    t1 = time.perf_counter()
    # to t_N - h, where our master's last recorded row is (the state compared), then the last step
    h_ns = int(round(spec["step"] * 1e9))
    ok = ex.simulate_until(stop_ns - h_ns)
    t_mid = time.perf_counter()
    final = {}
    for info in ex.slave_infos():
        if info.name.decode() != "plant":
            continue
        for v in ex.slave_variables(info.index):
            name = v.name.decode()
            if name in ("theta_true", "alpha_true") and v.type == CosimVariableType.REAL.value:
                final[name] = float(obs.last_real_values(info.index, [v.reference])[0])
    t_read = time.perf_counter() - t_mid
    ok = ok and ex.step(1)
    t2 = time.perf_counter() - t_read
    if not ok:
        raise RuntimeError("libcosim: simulate_until failed")
    sim = ex.status().current_time * 1e-9
    fraction = None
    if mode_ref is not None:
        _times, _steps, modes = series.time_series_integer_samples(*mode_ref, from_step=0, sample_count=n_steps + 10)
        fraction = float(np.mean(np.asarray(modes) == 1)) if len(modes) else None
    return {"engine": "libcosim", "sim_time": sim, "total_s": t2 - t0, "setup_s": t1 - t0, "loop_s": t2 - t1,
            "rtf": sim / (t2 - t1), "rtf_total": sim / (t2 - t0), "final": final, "balance_fraction": fraction,
            "note": "loop_s includes the FMUs' initialization (libcosim initializes on the first step)"}


def _child_fmpy(spec) -> dict:
    import fmpy.ssp.simulation  # noqa: F401 - imported before the clock starts

    from .ssp import simulate_fmpy

    t0 = time.perf_counter()
    r = simulate_fmpy(spec["ssp"], spec["duration"], spec["step"])
    total = time.perf_counter() - t0
    sim = float(r["time"][-1]) if r.size else 0.0
    i = int(np.argmin(np.abs(r["time"] - (spec["duration"] - spec["step"])))) if r.size else -1
    final = {c: float(r[f"plant.{c}"][i]) for c in ("theta_true", "alpha_true") if f"plant.{c}" in r.dtype.names}
    fraction = float(np.mean(r["controller.mode"] == 1)) if "controller.mode" in (r.dtype.names or ()) else None
    return {"engine": "fmpy_ssp", "sim_time": spec["duration"], "last_time": sim, "total_s": total,
            "rtf_total": spec["duration"] / total, "final": final, "balance_fraction": fraction,
            "note": "one call (load, instantiate, initialize, step, free): no separate loop time"}


def _controller_from_scenario(spec):
    from ihmpc_fmu.fmu import interface

    from . import scenario as scenario_mod

    scn = scenario_mod.load(spec["scenario"], spec["overrides"])
    types = {row[0]: row[1] for row in interface.parameter_table()}
    values = {row[0]: row[2] for row in interface.parameter_table()}
    given = {}
    for k, p in scn.instances["controller"].parameters.items():
        if k in types:
            given[k] = {"Real": float, "Integer": int, "String": str}[types[k]](p.value)
    values.update(given)
    return interface.make_controller(values, set(given))


def _use_fmu_code(fmu: str, work: str) -> str:
    """Put the controller FMU's bundled ``ihmpc_fmu``/``plant_fmu`` first on ``sys.path`` (the
    replay must run the code the FMU runs, not the working tree's)."""
    import zipfile

    dest = Path(work) / "controller_fmu_code"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest, [n for n in z.namelist() if n.startswith("resources/")])
    res = dest / "resources"
    for n in [n for n in sys.modules if n.split(".")[0] in ("ihmpc_fmu", "plant_fmu")]:
        del sys.modules[n]
    sys.path.insert(0, str(res))
    return str(res)


def _child_breakdown(spec) -> dict:
    """Replay the recorded measurements through PendulumController in-process; time its parts;
    collect the QPs of the balance samples and solve them with each QP solver."""
    code = _use_fmu_code(spec["fmus"]["controller"], spec["work"])
    d = np.load(spec["record_npz"])
    ctrl = _controller_from_scenario(spec)
    perf = time.perf_counter_ns
    acc = {"est": 0, "qp": 0}
    kf, mpc = ctrl.kf, ctrl.mpc
    orig = {"correct": kf.correct, "predict": kf.predict, "solve": mpc.solve}
    qp_args = []

    def timed(fn, bucket, keep=False):
        def w(*a):
            t = perf()
            r = fn(*a)
            acc[bucket] += perf() - t
            if keep:
                qp_args.append((np.array(a[0]), np.array(a[1]), np.array(a[2]), r.method))
            return r
        return w

    kf.correct = timed(orig["correct"], "est")
    kf.predict = timed(orig["predict"], "est")
    mpc.solve = timed(orig["solve"], "qp", keep=True)
    theta, alpha, ref, vm_fmu = d["theta"], d["alpha"], d["theta_ref"], d["Vm"]
    n = len(theta) if len(d["doStep"]) >= len(theta) else len(d["doStep"])
    total = np.zeros(n)
    est = np.zeros(n)
    qp = np.zeros(n)
    vm = np.zeros(n)
    bal = np.zeros(n, dtype=bool)
    for k in range(n):
        acc["est"] = acc["qp"] = 0
        t = perf()
        out = ctrl.step(float(theta[k]), float(alpha[k]), float(ref[k]))
        total[k] = (perf() - t) * 1e-9
        est[k], qp[k] = acc["est"] * 1e-9, acc["qp"] * 1e-9
        vm[k] = out.Vm
        bal[k] = out.mode == 1
    fmu = np.asarray(d["doStep"][:n])
    overhead = fmu - total
    methods = {}
    for *_a, m in qp_args:
        methods[m] = methods.get(m, 0) + 1
    import ihmpc_fmu

    res = {
        "code": ihmpc_fmu.__file__ if str(ihmpc_fmu.__file__).startswith(code) else "NOT the FMU's: "
        + str(ihmpc_fmu.__file__),
        "samples": n, "balance_samples": int(bal.sum()),
        "vm_max_abs_diff_vs_fmu": float(np.max(np.abs(vm - vm_fmu[:n]))) if n else None,
        "step_inprocess": _stats_us(total),
        "step_inprocess_balance": _stats_us(total[bal]),
        "estimator_balance": _stats_us(est[bal]),
        "qp_balance": _stats_us(qp[bal]),
        "rest_balance": _stats_us((total - est - qp)[bal]),
        "fmu_doStep": _stats_us(fmu),
        "fmu_doStep_balance": _stats_us(fmu[bal]),
        "fmu_overhead": {"median_us": float(np.median(overhead) * 1e6), "mean_us": float(np.mean(overhead) * 1e6)},
        "qp_methods": methods,
    }
    mpc.solve = orig["solve"]
    res["qp_solvers"] = _compare_qp_solvers(ctrl, qp_args, spec.get("qp_samples", 3000))
    return res


class _RecordingSolver:
    """Stands in for ``piqp.DenseSolver`` inside an IHMPC built for the comparison: records the
    QP data it is given (``setup``: P, G; each ``update``: c, h_l, h_u) and solves with piqp."""

    _factory = None  # the real piqp.DenseSolver

    def __init__(self):
        self.inner = type(self)._factory()
        self.P = self.G = None
        self.last = None

    @property
    def settings(self):
        return self.inner.settings

    @property
    def result(self):
        return self.inner.result

    def setup(self, *a, **k):
        names = ("P", "c", "A", "b", "G", "h_l", "h_u")
        args = dict(zip(names, a, strict=False)) | k
        self.P, self.G, self.A = args["P"], args["G"], args.get("A")
        self.last = {"c": args["c"], "h_l": args["h_l"], "h_u": args["h_u"]}
        return self.inner.setup(*a, **k)

    def update(self, **k):
        self.last = dict(k)
        return self.inner.update(**k)

    def solve(self):
        return self.inner.solve()


def _qp_recorder(ctrl):
    """An IHMPC like the controller's, with the fast path off and a recording piqp solver."""
    import piqp

    from ihmpc_fmu import ihmpc as ihmpc_mod

    real = piqp.DenseSolver
    _RecordingSolver._factory = real
    ihmpc_mod.piqp.DenseSolver = _RecordingSolver
    try:
        m = ihmpc_mod.IHMPC(ctrl.model, ctrl.tuning, fast_path=False)
    finally:
        ihmpc_mod.piqp.DenseSolver = real
    if not isinstance(m._solver, _RecordingSolver) or m._solver.A is not None:
        raise AttributeError("IHMPC does not set up its QP through piqp.DenseSolver as expected")
    return m


def _compare_qp_solvers(ctrl, qp_args, limit: int) -> dict:
    import piqp
    import scipy.sparse as sp

    if not qp_args:
        return {"note": "no balance samples: no QPs"}
    try:
        rec = _qp_recorder(ctrl)
        idx = np.unique(np.linspace(0, len(qp_args) - 1, min(limit, len(qp_args))).astype(int))
        qps = []
        for i in idx:
            rec.solve(*qp_args[i][:3])
            last = rec._solver.last
            if set(last) - {"c", "h_l", "h_u"}:
                raise AttributeError(f"unexpected QP update {sorted(last)}")
            qps.append((np.array(last["c"]), np.array(last["h_l"]), np.array(last["h_u"])))
        P, G = np.array(rec._solver.P), np.array(rec._solver.G)
    except (AttributeError, KeyError, TypeError) as e:
        return {"note": f"cannot capture the controller's QPs (the IHMPC internals changed?): {e}"}
    perf = time.perf_counter_ns
    nv = P.shape[0]
    out: dict = {"qps": len(qps), "variables": nv, "constraints": G.shape[0],
                 "note": "the same QPs (Problem 1 at the balance samples of the run), each solver warm-"
                         "started the way its API allows (vectors updated, matrices set up once)"}

    def run(name, solve_one):
        times, xs, bad = [], [], 0
        try:
            for c, hl, hu in qps:
                t = perf()
                x, ok = solve_one(c, hl, hu)
                times.append((perf() - t) * 1e-9)
                xs.append(x)
                bad += int(not ok)
        except Exception as e:  # noqa: BLE001 - a solver's failure is a result of the benchmark
            out[name] = {"error": f"{type(e).__name__}: {e}"}
            return None
        out[name] = {**_stats_us(times), "not_solved": bad}
        return xs

    def piqp_dense():
        s = piqp.DenseSolver()
        s.settings.eps_abs, s.settings.eps_rel, s.settings.max_iter = 1e-9, 1e-10, 200
        c0, hl0, hu0 = qps[0]
        s.setup(np.asfortranarray(P), c0, None, None, np.asfortranarray(G), hl0, hu0)

        def one(c, hl, hu):
            s.update(c=c, h_l=hl, h_u=hu)
            st = s.solve()
            return np.array(s.result.x), st == piqp.PIQP_SOLVED
        return one

    def piqp_sparse():
        s = piqp.SparseSolver()
        s.settings.eps_abs, s.settings.eps_rel, s.settings.max_iter = 1e-9, 1e-10, 200
        c0, hl0, hu0 = qps[0]
        s.setup(sp.csc_matrix(np.triu(P)), c0, None, None, sp.csc_matrix(G), hl0, hu0)

        def one(c, hl, hu):
            s.update(c=c, h_l=hl, h_u=hu)
            st = s.solve()
            return np.array(s.result.x), st == piqp.PIQP_SOLVED
        return one

    ref = run("piqp_dense", piqp_dense())
    run_sparse = run("piqp_sparse", piqp_sparse())
    results = {"piqp_sparse": run_sparse}
    try:
        import clarabel
    except ImportError:
        out["clarabel"] = {"note": "not installed"}
    else:
        def clarabel_one():
            A = sp.csc_matrix(np.vstack([G, -G]))
            Pu = sp.csc_matrix(np.triu(P))
            st = clarabel.DefaultSettings()
            st.verbose = False
            c0, hl0, hu0 = qps[0]
            big = 1e20
            b0 = np.minimum(np.concatenate([hu0, -hl0]), big)
            solver = clarabel.DefaultSolver(Pu, c0, A, b0, [clarabel.NonnegativeConeT(A.shape[0])], st)

            def one(c, hl, hu):
                solver.update(q=c, b=np.minimum(np.concatenate([hu, -hl]), big))
                r = solver.solve()
                return np.array(r.x), str(r.status) == "Solved"
            return one
        results["clarabel"] = run("clarabel", clarabel_one())
    try:
        import osqp
    except ImportError:
        out["osqp"] = {"note": "not installed"}
    else:
        def osqp_one():
            s = osqp.OSQP()
            c0, hl0, hu0 = qps[0]
            s.setup(sp.csc_matrix(np.triu(P)), c0, sp.csc_matrix(G), hl0, hu0, eps_abs=1e-9, eps_rel=1e-9,
                    verbose=False, polish=True, max_iter=20000)

            def one(c, hl, hu):
                s.update(q=c, l=hl, u=hu)
                r = s.solve()
                return np.array(r.x), r.info.status_val == 1
            return one
        results["osqp"] = run("osqp", osqp_one())
    if ref is not None:
        def f(x, c):
            return 0.5 * x @ P @ x + c @ x

        for name, xs in results.items():
            if xs is not None and isinstance(out.get(name), dict) and "error" not in out[name]:
                diffs = [float(np.max(np.abs(a - b))) for a, b in zip(xs, ref, strict=True)]
                rel = [abs(f(a, q[0]) - f(b, q[0])) / max(1.0, abs(f(b, q[0]))) for a, b, q in zip(xs, ref, qps,
                                                                                              strict=True)]
                out[name]["max_abs_diff_vs_piqp_dense"] = max(diffs)
                out[name]["max_rel_objective_diff_vs_piqp_dense"] = float(max(rel))
    return out


def _child_main(argv) -> int:
    engine, spec_path, out_path = argv
    spec = json.loads(Path(spec_path).read_text())
    _pin(spec.get("cpu"))
    for m in _PRELOAD:
        try:
            __import__(m)
        except ImportError:
            pass
    fn = {"ours": lambda s: _child_ours(s, False), "ours_ssp": lambda s: _child_ours(s, True),
          "ours_lean": lambda s: _child_ours(s, False, lean=True),
          "libcosim": _child_libcosim, "fmpy_ssp": _child_fmpy, "breakdown": _child_breakdown}[engine]
    res = fn(spec)
    Path(out_path).write_text(json.dumps(res, indent=1))
    return 0


def _spawn(engine: str, spec: dict, work: Path, env: dict | None = None, timeout: float = 1200.0) -> dict:
    sp = work / f"spec_{engine}.json"
    sp.write_text(json.dumps(spec))
    op = work / f"out_{engine}.json"
    e = dict(os.environ if env is None else env)
    e.update({k: v for k, v in _SINGLE_THREAD.items() if k not in e})
    try:
        r = subprocess.run([sys.executable, "-m", "cosim.bench", "--child", engine, str(sp), str(op)],
                           capture_output=True, text=True, timeout=timeout, env=e)
    except subprocess.TimeoutExpired:
        return {"engine": engine, "error": f"timed out after {timeout:g} s"}
    if r.returncode != 0 or not op.is_file():
        lines = [ln for ln in (r.stderr or r.stdout).strip().splitlines() if ln.strip()]
        return {"engine": engine, "error": (lines[-1] if lines else f"exit {r.returncode}")[:500]}
    return json.loads(op.read_text())


# ---------------------------------------------------------------- the benchmark
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run_bench(out_dir: str | Path = "results/bench", *, scenario: str = "paper", duration: float | None = None,
              overrides=(), fmu_dir: str | Path = "build", auto_build: bool = True, cpu: int | None = None,
              qp_samples: int = 3000, repeat: int = 3,
              engines=("ours", "ours_lean", "ours_ssp", "libcosim", "fmpy_ssp"), log=print,
              controllers=("native", "python"), compare: str = "balance") -> dict:
    """Run the benchmark (see the module doc); returns the contents of ``bench.json``.  Each engine
    runs ``repeat`` times (in rotating order); the fastest run of each is reported."""
    from . import scenario as scenario_mod
    from .runner import resolve_fmus
    from .ssp import export_ssp, python_fmu_host_env

    if repeat < 1:
        raise UserError(f"--repeat must be >= 1, got {repeat}")
    if cpu is not None and not hasattr(os, "sched_getaffinity"):
        raise UserError(f"--cpu {cpu}: pinning to a CPU is not supported on this platform")
    if cpu is not None and cpu not in os.sched_getaffinity(0):
        allowed = ", ".join(map(str, sorted(os.sched_getaffinity(0))))
        raise UserError(f"--cpu {cpu}: not a CPU this process may run on (available: {allowed})")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise UserError(f"--duration must be > 0, got {duration!r}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create the output folder {out}: {e.strerror}") from None
    if duration is not None:
        try:
            scenario_mod.steps_for(duration, scenario_mod.load(scenario, list(overrides)).step)
        except UserError as e:
            raise UserError(f"--duration {duration:g}: {e}") from None
    ov = list(overrides) + ([f"scenario.duration={duration!r}"] if duration is not None else [])
    scn = scenario_mod.load(scenario, ov)
    cmp_scn = scenario_mod.load(compare, ov)
    for sc in (scn, cmp_scn):
        if "controller" not in sc.instances or "plant" not in sc.instances:
            raise UserError(f"{sc.name}: the benchmark needs the instances 'controller' and 'plant'")
    for c in controllers:
        if c not in ("native", "python"):
            raise UserError(f"unknown controller {c!r} (native, python)")
    if cpu is None and hasattr(os, "sched_getaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        cpu = cpus[-1] if cpus else None
    notes = []
    timed = [e for e in engines if e in ("ours", "ours_lean")]  # on the scenario
    compared = [e for e in engines if e not in timed]  # on the comparison's SSP system
    eng: dict[str, dict[str, dict]] = {}
    breakdown: dict = {"error": "needs the Python controller's 'ours' run"}
    with tempfile.TemporaryDirectory(prefix="cosim_bench_") as tmp:
        work = Path(tmp)
        for ctl in controllers:
            paths = resolve_fmus(scn, fmu_dir, auto_build, controller=ctl)
            cmp_paths = resolve_fmus(cmp_scn, fmu_dir, auto_build, controller=ctl)
            ssp, ssp_notes = export_ssp(cmp_scn, cmp_paths, work / f"{cmp_scn.name}_{ctl}.ssp")
            notes += [f"SSP ({ctl}): {n}" for n in ssp_notes]
            base = {"overrides": ov, "duration": scn.duration, "step": scn.step, "cpu": cpu,
                    "qp_samples": qp_samples, "work": str(work)}
            spec = dict(base, scenario=str(scenario), fmus={n: str(Path(p).resolve()) for n, p in paths.items()},
                        ssp=str(ssp), record_npz=str(work / f"ours_{ctl}.npz"))
            spec_cmp = dict(base, scenario=str(compare), duration=cmp_scn.duration,
                            fmus={n: str(Path(p).resolve()) for n, p in cmp_paths.items()}, ssp=str(ssp))
            runs: dict[str, list[dict]] = {name: [] for name in engines}
            order = timed + compared
            for r in range(repeat):
                for name in order[r % len(order):] + order[:r % len(order)]:  # rotate: spread the noise
                    log(f"cosim bench: {ctl} controller, run {r + 1}/{repeat}: {name} ...")
                    env = python_fmu_host_env() if name == "libcosim" and ctl == "python" else None
                    sp_r = dict(spec if name in timed else spec_cmp, record_npz=str(work / f"ours_{ctl}_{r}.npz"))
                    res_r = _spawn(name, sp_r, work, env)
                    if name == "ours" and "error" not in res_r:
                        res_r["_npz"] = sp_r["record_npz"]
                    runs[name].append(res_r)
            eng[ctl] = {}
            for name, rs in runs.items():
                ok = [x for x in rs if "error" not in x]
                eng[ctl][name] = dict(min(ok, key=lambda x: x["total_s"])) if ok else rs[-1]
                if ok:
                    eng[ctl][name]["repeats_total_s"] = [x["total_s"] for x in ok]
            if ctl == "python" and "error" not in eng[ctl].get("ours", {"error": 1}):
                log("cosim bench: the Python controller's step breakdown and QP solvers ...")
                breakdown = _spawn("breakdown", dict(spec, record_npz=eng[ctl]["ours"]["_npz"]), work)
            for e in eng[ctl].values():
                e.pop("_npz", None)
    main = controllers[0]
    summary = {"scenario": scn.name, "comparison_scenario": cmp_scn.name, "duration": scn.duration,
               "comparison_duration": cmp_scn.duration, "step": scn.step, "controllers": list(controllers)}

    def ratio(ctl, name):
        o, ref = eng[ctl].get(name, {}), eng[ctl].get("ours_ssp", {})
        if "total_s" not in o or "total_s" not in ref:
            return None
        unbalanced = {n: e.get("balance_fraction") for n, e in eng[ctl].items()
                      if n in compared and (e.get("balance_fraction") or 0.0) < BALANCE_MIN}
        if unbalanced:
            notes.append(f"{ctl}: no ratio vs {name}: an engine did not balance the comparison system "
                         f"(balance fraction {unbalanced}; at least {BALANCE_MIN:g} needed)")
            return None
        return o["total_s"] / ref["total_s"]

    for ctl in controllers:
        ours = eng[ctl].get("ours", {})
        st = ours.get("controller_doStep", {})
        summary[f"rtf_{ctl}"] = ours.get("rtf")
        summary[f"rtf_total_{ctl}"] = ours.get("rtf_total")
        summary[f"controller_step_{ctl}_p50_us"] = st.get("p50_us")
        summary[f"controller_step_{ctl}_p99_us"] = st.get("p99_us")
        plant_us = ours.get("plant_doStep", {}).get("mean_us", 0.0)
        summary[f"master_overhead_per_step_{ctl}_us"] = (
            ours["loop_s"] / ours["steps"] * 1e6 - st.get("mean_us", 0.0) - plant_us if ours.get("steps") else None)
        sfx = "" if ctl == main else f"_{ctl}"
        summary[f"ratio_vs_libcosim{sfx}"] = ratio(ctl, "libcosim")
        summary[f"ratio_vs_fmpy_ssp{sfx}"] = ratio(ctl, "fmpy_ssp")
        if "ecos" in eng[ctl]:
            summary[f"ratio_vs_ecos{sfx}"] = ratio(ctl, "ecos")
        summary[f"balance_fraction{sfx}"] = {n: e.get("balance_fraction") for n, e in eng[ctl].items()}
    ours = eng[main].get("ours", {})
    summary.update({
        "rtf": ours.get("rtf"), "rtf_total": ours.get("rtf_total"),
        "rtf_lean_record": eng[main].get("ours_lean", {}).get("rtf"),
        "controller_step_p50_us": summary[f"controller_step_{main}_p50_us"],
        "controller_step_p99_us": summary[f"controller_step_{main}_p99_us"],
        "master_overhead_per_step_us": summary[f"master_overhead_per_step_{main}_us"],
        "plant_step_p99_us": ours.get("plant_doStep", {}).get("p99_us"),
        "engines": eng[main],
        "engines_by_controller": eng,
        "controller": {k: v for k, v in breakdown.items() if k != "qp_solvers"},
        "plant": {"fmu_doStep": ours.get("plant_doStep")},
        "qp_solvers": breakdown.get("qp_solvers"),
        "repeat": repeat,
        "comparison": (f"ratios: like with like, the SSP's system of the {cmp_scn.name!r} scenario (time signals "
                       "constant at their start values, Jacobi order; it balances, so the MPC runs in the timed "
                       "part) in every engine; rtf: our master on the scenario with its signals, Gauss-Seidel"),
        "machine": {"cpu": _cpu_model(), "pinned_cpu": cpu, "python": platform.python_version(),
                    "platform": platform.platform()},
    })
    try:
        import ecospy  # noqa: F401
    except ImportError:
        notes.append("ecospy (the ecos C++ engine) is not installed: no ecos comparison")
    # agreement of the engines' final states (same system, same FMUs)
    fin = {k: v.get("final") for k, v in eng[main].items() if v.get("final")}
    if "ours_ssp" in fin:
        summary["final_state_diff_vs_ours_ssp"] = {
            k: max(abs(v[c] - fin["ours_ssp"][c]) for c in v if c in fin["ours_ssp"]) for k, v in fin.items()
            if k != "ours_ssp" and k != "ours" and v}
    d = summary.get("final_state_diff_vs_ours_ssp", {})
    if d.get("fmpy_ssp"):
        notes.append(f"fmpy.ssp's final state differs from ours by {d['fmpy_ssp']:.2g} rad (libcosim's by "
                     f"{d.get('libcosim', float('nan')):.2g}): fmpy.ssp sets every connector to 0 before its "
                     "first step instead of exchanging the initial outputs, so its controller's first sample "
                     "sees theta = alpha = 0")
    targets = {}
    for name, (op, goal) in TARGETS.items():
        v = summary.get(name)
        met = None if v is None else (v >= goal if op == ">=" else v <= goal)
        targets[name] = {"target": f"{op} {goal:g}", "value": v, "met": met}
    summary["targets"] = targets
    notes += _explain(summary)
    summary["notes"] = notes
    (out / "bench.json").write_text(json.dumps(summary, indent=2, allow_nan=False, default=_json_default) + "\n")
    return summary


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o))


def _explain(s: dict) -> list[str]:
    """What bounds each missed target, from the measured numbers."""
    notes = []
    t = s["targets"]
    fmu = (s["engines"].get("ours", {}).get("controller_doStep") or {})
    plant = (s["engines"].get("ours", {}).get("plant_doStep") or {})
    ours = s["engines"].get("ours", {})
    if t["rtf"]["met"] is False and fmu and ours.get("steps"):
        step_us = s["step"] * 1e6
        per = ours["loop_s"] / ours["steps"] * 1e6
        master = s.get("master_overhead_per_step_us") or 0.0
        goal = TARGETS["rtf"][1]
        notes.append(f"rtf {s['rtf']:.1f} < {goal:g}: a {step_us / 1e3:g} ms step costs {per:.1f} us of wall time "
                     f"(rtf {goal:g} needs <= {step_us / goal:.0f} us): the controller FMU's doStep "
                     f"{fmu.get('mean_us', 0):.1f} us on average, the plant's {plant.get('mean_us', 0):.1f} us, and "
                     f"{master:.1f} us of the master's own work outside the doSteps (input and output transfer "
                     f"through fmpy's ctypes calls, recording {ours.get('recorded', 0)} columns, timing). Recording "
                     f"only {', '.join(LEAN_RECORD)}: rtf {s.get('rtf_lean_record') or float('nan'):.1f}.")
    for key in ("controller_step_p50_us", "controller_step_p99_us"):
        if t[key]["met"] is False:
            notes.append(f"controller doStep {key.split('_')[2]} {s[key]:.1f} us > {TARGETS[key][1]:g} us (through "
                         "fmpy's ctypes call, about 1 us of which is the call itself; preemption on a shared VM "
                         "shows in the tail)")
    if t["ratio_vs_libcosim"]["met"] is False:
        notes.append("ratio vs libcosim < 2: both engines spend most of the time inside the same controller FMU; "
                     "the ratio is bounded by (controller + plant step) / (that + libcosim's per-step overhead).")
    if t["ratio_vs_fmpy_ssp"]["met"] is False:
        notes.append("ratio vs fmpy.ssp < 1: see the engines' total and setup times.")
    return notes


def format_table(s: dict) -> str:
    lines = [f"cosim bench: {s['scenario']}, {s['duration']:g} s simulated, step {s['step'] * 1e3:g} ms, "
             f"CPU {s['machine']['cpu']} (pinned to #{s['machine']['pinned_cpu']})", ""]
    lines.append(f"{'engine':<10} {'system':<32} {'total s':>8} {'setup s':>8} {'loop s':>8} {'rtf':>7} "
                 f"{'rtf tot':>7}")
    sysdesc = {"ours": "scenario, signals, Gauss-Seidel", "ours_lean": "same, 5 columns recorded",
               "ours_ssp": "SSP system, Jacobi",
               "libcosim": "SSP system (libcosim)", "fmpy_ssp": "SSP system (fmpy.ssp)"}

    def f(v, fmt):
        return format(v, fmt) if isinstance(v, int | float) else "-"

    for name, e in s["engines"].items():
        if "error" in e:
            lines.append(f"{name:<10} error: {e['error']}")
            continue
        lines.append(f"{name:<10} {sysdesc.get(name, ''):<32} {f(e.get('total_s'), '8.2f')} "
                     f"{f(e.get('setup_s'), '8.2f')} {f(e.get('loop_s'), '8.2f')} {f(e.get('rtf'), '7.1f')} "
                     f"{f(e.get('rtf_total'), '7.1f')}")
    lines.append("")
    c = s.get("controller", {})
    if "error" not in c and c:
        lines.append(f"{'per step (us)':<40} {'mean':>8} {'p50':>8} {'p99':>8} {'max':>9}")
        rows = [("controller FMU doStep (all samples)", c.get("fmu_doStep")),
                ("controller FMU doStep (balance)", c.get("fmu_doStep_balance")),
                ("PendulumController.step in-process", c.get("step_inprocess")),
                ("  in balance", c.get("step_inprocess_balance")),
                ("    estimator (Kalman correct+predict)", c.get("estimator_balance")),
                ("    QP (IHMPC.solve)", c.get("qp_balance")),
                ("    rest (supervisor, filters)", c.get("rest_balance")),
                ("plant FMU doStep", (s.get("plant") or {}).get("fmu_doStep"))]
        for label, st in rows:
            if st:
                lines.append(f"{label:<40} {st['mean_us']:8.1f} {st['p50_us']:8.1f} {st['p99_us']:8.1f} "
                             f"{st['max_us']:9.1f}")
        oh = c.get("fmu_overhead", {})
        lines.append(f"{'FMU overhead (doStep - in-process)':<40} {oh.get('mean_us', float('nan')):8.1f} "
                     f"{oh.get('median_us', float('nan')):8.1f}   (mean, median)")
        lines.append(f"QP methods: {c.get('qp_methods')}; in-process Vm vs FMU max |diff| "
                     f"{c.get('vm_max_abs_diff_vs_fmu')}")
    elif c:
        lines.append(f"controller breakdown: error: {c.get('error')}")
    q = s.get("qp_solvers") or {}
    if q.get("qps"):
        lines.append("")
        lines.append(f"QP solvers on {q['qps']} QPs ({q['variables']} variables, {q['constraints']} constraints), us:")
        for name in ("piqp_dense", "piqp_sparse", "clarabel", "osqp"):
            st = q.get(name)
            if not st:
                continue
            if "mean_us" in st:
                d = st.get("max_abs_diff_vs_piqp_dense")
                r = st.get("max_rel_objective_diff_vs_piqp_dense")
                lines.append(f"  {name:<12} mean {st['mean_us']:8.1f}  p50 {st['p50_us']:8.1f}  p99 {st['p99_us']:8.1f}"
                             f"  not solved {st.get('not_solved', 0)}"
                             + (f"  max|x - x_piqp| {d:.1e}, objective rel. diff {r:.1e}" if d is not None else ""))
            else:
                lines.append(f"  {name:<12} {st.get('note') or st.get('error')}")
    lines.append("")
    for name, t in s["targets"].items():
        v = t["value"]
        mark = "met" if t["met"] else ("MISSED" if t["met"] is False else "n/a")
        lines.append(f"target {name:<24} {t['target']:>8}  measured {f(v, '.2f'):>8}  {mark}")
    for n in s.get("notes", []):
        lines.append(f"note: {n}")
    return "\n".join(lines)


# ---------------------------------------------------------------- CLI
def _cli(args) -> int:
    out = Path(args.out)
    s = run_bench(out, scenario=args.scenario, duration=args.duration, overrides=args.set, fmu_dir=args.fmu_dir,
                  auto_build=not args.no_build, cpu=args.cpu, qp_samples=args.qp_samples, repeat=args.repeat,
                  log=(lambda m: print(m, file=sys.stderr)) if not args.quiet else (lambda m: None),
                  controllers=("native", "python") if args.controller == "native" else ("python",))
    print(format_table(s))
    print(f"wrote {out / 'bench.json'}")
    failed = [n for n, e in s["engines"].items() if "error" in e]
    if "ours" in failed or "ours_ssp" in failed:
        return 1
    return 0


def register(sub) -> None:
    """Add ``cosim bench`` to the CLI's subparsers."""
    from .options import add_fmu_options

    b = sub.add_parser("bench", help="time our master against libcosim and fmpy.ssp; controller step breakdown")
    b.add_argument("--out", default="results/bench", help="output folder for bench.json (default results/bench/)")
    b.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's, 45 s for paper)")
    b.add_argument("--scenario", default="paper", help="scenario to time (default paper)")
    add_fmu_options(b, "override, as in cosim run")
    b.add_argument("--cpu", type=int, help="CPU to pin every timed process to (default: the last one available)")
    b.add_argument("--repeat", type=int, default=3, help="runs of each engine; the fastest is reported (default 3)")
    b.add_argument("--qp-samples", type=int, default=3000, help="QPs in the solver comparison (default 3000)")
    b.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    b.set_defaults(func=_cli)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(_child_main(sys.argv[2:]))
    print("usage: cosim bench [--out DIR] [--duration S]", file=sys.stderr)
    sys.exit(2)
