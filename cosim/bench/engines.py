"""The engines ``cosim bench`` times, each run in its own child process (:mod:`cosim.bench.child`).

Each takes the child's spec (scenario, overrides, FMU paths, SSP, duration, step) and returns what it
measured: wall times (``total_s``: the same work in every engine, from reading its own input (our
scenario file, the others' SSP) to the FMUs freed, ``setup_s``, ``loop_s``), ``rtf``, the plant's
``final`` state at t_N - h (the last row our master records) and ``balance_fraction`` (share of the
controller's samples in mode 1).  No module-level import beyond the standard library: an engine's
process loads only what that engine uses (ecos no numpy).
"""

from __future__ import annotations

import time
from pathlib import Path

LEAN_RECORD = ("theta", "alpha", "theta_ref", "Vm", "mode")  # what a study needs
FINAL = ("theta_true", "alpha_true")  # the plant state compared between engines
ECOS_MODE_EVERY = 10  # ecos: the controller's mode read every this many steps (one ctypes call each)


def stats_us(x) -> dict:
    """mean, p50, p99, max (us) and count of the times ``x`` (s)."""
    import numpy as np

    x = np.asarray(x, dtype=float) * 1e6
    if not x.size:
        return {}
    return {"mean_us": float(np.mean(x)), "p50_us": float(np.percentile(x, 50)), "p99_us": float(np.percentile(x, 99)),
            "max_us": float(np.max(x)), "n": int(x.size)}


def _scenario(spec, ssp_equiv: bool):
    from .. import scenario as scenario_mod
    from ..ssp import ssp_equivalent

    scn = scenario_mod.load(spec["scenario"], spec["overrides"])
    return ssp_equivalent(scn) if ssp_equiv else scn


def ours(spec, ssp_equiv: bool = False, lean: bool = False) -> dict:
    """Our master (no file writing) on the scenario, or on its SSP system (``ssp_equiv``).  The
    compiled C loop is loaded before the clock starts, like the libraries in ``child.PRELOAD``; the
    scenario file is read inside it, as libcosim and ecos parse their SSP inside theirs."""
    import numpy as np

    from .. import scenario as scenario_mod  # noqa: F401 - the module imported before the clock starts
    from .. import ssp  # noqa: F401
    from ..fastloop import library
    from ..master import build_master

    library()

    t0 = time.perf_counter()
    scn = _scenario(spec, ssp_equiv)
    if lean:  # record only what a study needs: fewer controller outputs to read each step
        scn.record = {c: r for c, r in scn.record.items() if c in LEAN_RECORD}
    paths = {n: Path(p) for n, p in spec["fmus"].items()}
    master = build_master(scn, paths)
    res = master.run(scn.duration)
    total = time.perf_counter() - t0
    if res.error is not None:
        raise RuntimeError(f"our master failed: {res.error}")
    return {"engine": "ours_ssp" if ssp_equiv else ("ours_lean" if lean else "ours"), "order": res.order,
            "recorded": len(scn.record),
            "recorded_controller_outputs": sum(1 for r in scn.record.values() if r.startswith("controller.")),
            "sim_time": res.sim_time,
            "total_s": total, "loop_s": res.loop_time, "setup_s": total - res.loop_time,
            "rtf": res.sim_time / res.loop_time, "rtf_total": res.sim_time / total,
            "steps": int(res.n_rows),
            "controller_doStep": stats_us(res.step_times.get("controller", [])),
            "plant_doStep": stats_us(res.step_times.get("plant", [])),
            "final": {c: float(res[c][-1]) for c in FINAL if c in res},
            "balance_fraction": float(np.mean(res["mode"] == 1)) if "mode" in res and res.n_rows else None}


def libcosim(spec) -> dict:
    """libcosimpy (Open Simulation Platform's C++ engine) on the SSP, single-threaded (the bench's SSP
    sets ``numWorkerThreads="0"``: two FMUs on one pinned CPU gain nothing from a thread pool); its
    teardown (the execution freed) is inside the clock, as ours is."""
    import gc

    import numpy as np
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
            if name in FINAL and v.type == CosimVariableType.REAL.value:
                final[name] = float(obs.last_real_values(info.index, [v.reference])[0])
    t_read = time.perf_counter() - t_mid
    ok = ok and ex.step(1)
    t_end = time.perf_counter()
    if not ok:
        raise RuntimeError("libcosim: simulate_until failed")
    sim = ex.status().current_time * 1e-9
    fraction = None
    if mode_ref is not None:
        _times, _steps, modes = series.time_series_integer_samples(*mode_ref, from_step=0, sample_count=n_steps + 10)
        fraction = float(np.mean(np.asarray(modes) == 1)) if len(modes) else None
    t_off = time.perf_counter()
    del ex, obs, series  # the execution, its slaves and their FMU instances freed
    gc.collect()
    t2 = time.perf_counter() - t_read - (t_off - t_end)
    t_loop_end = t_end - t_read
    return {"engine": "libcosim", "sim_time": sim, "total_s": t2 - t0, "setup_s": t1 - t0,
            "loop_s": t_loop_end - t1, "steps": n_steps, "rtf": sim / (t_loop_end - t1), "rtf_total": sim / (t2 - t0),
            "final": final, "balance_fraction": fraction,
            "note": "loop_s includes the FMUs' initialization (libcosim initializes on the first step)"}


def fmpy_ssp(spec) -> dict:
    """``fmpy.ssp.simulation.simulate_ssp`` on the SSP (parameters from its bindings)."""
    import fmpy.ssp.simulation  # noqa: F401 - imported before the clock starts
    import numpy as np

    from ..ssp import simulate_fmpy

    t0 = time.perf_counter()
    r = simulate_fmpy(spec["ssp"], spec["duration"], spec["step"])
    total = time.perf_counter() - t0
    sim = float(r["time"][-1]) if r.size else 0.0
    i = int(np.argmin(np.abs(r["time"] - (spec["duration"] - spec["step"])))) if r.size else -1
    final = {c: float(r[f"plant.{c}"][i]) for c in FINAL if f"plant.{c}" in r.dtype.names}
    fraction = float(np.mean(r["controller.mode"] == 1)) if "controller.mode" in (r.dtype.names or ()) else None
    return {"engine": "fmpy_ssp", "sim_time": spec["duration"], "last_time": sim, "total_s": total,
            "rtf_total": spec["duration"] / total, "final": final, "balance_fraction": fraction,
            "note": "one call (load, instantiate, initialize, step, free): no separate loop time"}


def ecos_unavailable() -> str | None:
    """Why ecospy (the ecos C++ engine) cannot run here, or None when it loads."""
    try:
        import ecospy  # noqa: F401 - loads libecosc.so, which needs the system's libtbb12
    except ImportError:
        return "ecospy (the ecos C++ engine) is not installed (pip install ecospy)"
    except OSError as e:
        return f"ecospy (the ecos C++ engine) does not load: {e} (on Debian/Ubuntu: apt-get install libtbb12)"
    return None


def ecos(spec) -> dict:
    """ecospy (``EcosSimulation`` from the SSP, its parameter set applied at ``init``), stepped in blocks
    of ECOS_MODE_EVERY steps with the controller's mode read after each block."""
    from ecospy import EcosLib, EcosSimulation

    EcosLib.set_log_level("warn")
    h, n = spec["step"], int(round(spec["duration"] / spec["step"]))
    t0 = time.perf_counter()
    sim = EcosSimulation(ssp_path=str(Path(spec["ssp"]).resolve()), step_size=h)
    if not sim.init(parameter_set=spec["ssp_parameter_set"]):
        raise RuntimeError(f"ecos: init failed: {EcosLib.get_last_error()}")
    t1 = time.perf_counter()
    modes, done, t_read = [], 0, 0.0
    while done < n - 1:  # to t_N - h, where our master's last recorded row is (the state compared)
        k = min(ECOS_MODE_EVERY, n - 1 - done)
        sim.step(k)
        done += k
        modes.append(sim.get_integer("controller::mode"))
    t_mid = time.perf_counter()
    final = {c: sim.get_real(f"plant::{c}") for c in FINAL}
    t_read = time.perf_counter() - t_mid
    sim.step(1)
    t_loop = time.perf_counter() - t_read
    t_sim = sim.get_time()
    sim.terminate()
    sim.free()
    t2 = time.perf_counter() - t_read
    return {"engine": "ecos", "sim_time": t_sim, "total_s": t2 - t0, "setup_s": t1 - t0, "loop_s": t_loop - t1,
            "steps": n,
            "rtf": t_sim / (t_loop - t1), "rtf_total": t_sim / (t2 - t0), "final": final,
            "balance_fraction": sum(m == 1 for m in modes) / len(modes) if modes else None,
            "note": f"balance_fraction from the mode every {ECOS_MODE_EVERY} steps"}


def floor(spec) -> dict:
    from .floor import floor as run

    return run(spec)


ENGINES = {"floor": floor, "ours": ours, "ours_ssp": lambda s: ours(s, ssp_equiv=True),
           "ours_lean": lambda s: ours(s, lean=True), "libcosim": libcosim, "fmpy_ssp": fmpy_ssp, "ecos": ecos}
