"""``bench.json``: the engines' best runs turned into the summary, the targets and the notes that say
what bounds a missed target."""

from __future__ import annotations

import platform
from pathlib import Path

from .engines import LEAN_RECORD

TARGETS = {  # name: (comparison, value) - goals of the project, not tests
    "rtf": (">=", 100.0),
    "controller_step_p50_us": ("<=", 10.0),
    "controller_step_p99_us": ("<=", 25.0),
    "ratio_vs_libcosim": (">=", 3.0),  # libcosim single-threaded (numWorkerThreads="0"), its best here
    "ratio_vs_fmpy_ssp": (">=", 1.0),
    "master_vs_floor_median": ("<=", 1.15),  # ours_ssp's loop per step over the minimal C host's, medians
}
ON_SSP = ("ours_ssp", "libcosim", "ecos")  # the engines with a loop time on the floor's system
BALANCE_MIN = 0.9  # an engine that balanced less of the comparison run than this makes no ratio
COMPARED = ("libcosim", "fmpy_ssp", "ecos")  # the other engines, each against ours_ssp


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ratio(engines: dict, name: str, ctl: str, notes: list) -> float | None:
    """``name``'s wall time over ours_ssp's on the comparison system; None (and a note) when an engine
    did not balance at least BALANCE_MIN of it."""
    o, ref = engines.get(name, {}), engines.get("ours_ssp", {})
    if "total_s" not in o or "total_s" not in ref:
        return None
    unbalanced = {n: e.get("balance_fraction") for n, e in engines.items()
                  if (n == "ours_ssp" or n in COMPARED) and (e.get("balance_fraction") or 0.0) < BALANCE_MIN}
    if unbalanced:
        notes.append(f"{ctl}: no ratio vs {name}: an engine did not balance the comparison system "
                     f"(balance fraction {unbalanced}; at least {BALANCE_MIN:g} needed)")
        return None
    return o["total_s"] / ref["total_s"]


def _median(xs) -> float | None:
    import statistics

    return statistics.median(xs) if xs else None


def summarize(eng: dict[str, dict[str, dict]], *, scn, cmp_scn, repeat: int, cpu: int | None,
              notes: list[str]) -> dict:
    """The contents of ``bench.json`` from ``eng[controller][engine]`` (each engine's best run)."""
    controllers = list(eng)
    main = controllers[0]
    s = {"scenario": scn.name, "comparison_scenario": cmp_scn.name, "duration": scn.duration,
         "comparison_duration": cmp_scn.duration, "step": scn.step, "controllers": controllers}
    for ctl in controllers:
        ours = eng[ctl].get("ours", {})
        st = ours.get("controller_doStep", {})
        s[f"rtf_{ctl}"] = ours.get("rtf")
        s[f"rtf_total_{ctl}"] = ours.get("rtf_total")
        s[f"controller_step_{ctl}_p50_us"] = st.get("p50_us")
        s[f"controller_step_{ctl}_p99_us"] = st.get("p99_us")
        plant_us = ours.get("plant_doStep", {}).get("mean_us", 0.0)
        s[f"master_overhead_per_step_{ctl}_us"] = (
            ours["loop_s"] / ours["steps"] * 1e6 - st.get("mean_us", 0.0) - plant_us if ours.get("steps") else None)
        sfx = "" if ctl == main else f"_{ctl}"
        for name in COMPARED:
            if name in eng[ctl]:
                s[f"ratio_vs_{name}{sfx}"] = _ratio(eng[ctl], name, ctl, notes)
        s[f"balance_fraction{sfx}"] = {n: e.get("balance_fraction") for n, e in eng[ctl].items()}
        floor = _median(eng[ctl].get("floor", {}).get("repeats_loop_us_per_step"))
        s[f"floor_us_per_step{sfx}"] = floor
        s[f"ratio_to_floor{sfx}"] = {
            n: _median(eng[ctl][n].get("repeats_loop_us_per_step")) / floor for n in ON_SSP
            if floor and _median(eng[ctl].get(n, {}).get("repeats_loop_us_per_step"))}
        s[f"master_vs_floor_median{sfx}"] = s[f"ratio_to_floor{sfx}"].get("ours_ssp")
    ours = eng[main].get("ours", {})
    s.update({
        "rtf": ours.get("rtf"), "rtf_total": ours.get("rtf_total"),
        "rtf_lean_record": eng[main].get("ours_lean", {}).get("rtf"),
        "controller_step_p50_us": s[f"controller_step_{main}_p50_us"],
        "controller_step_p99_us": s[f"controller_step_{main}_p99_us"],
        "master_overhead_per_step_us": s[f"master_overhead_per_step_{main}_us"],
        "plant_step_p99_us": ours.get("plant_doStep", {}).get("p99_us"),
        "engines": eng[main],
        "engines_by_controller": eng,
        "plant": {"fmu_doStep": ours.get("plant_doStep")},
        "repeat": repeat,
        "comparison": (f"ratios: like with like, the SSP's system of the {cmp_scn.name!r} scenario (time signals "
                       "constant at their start values, Jacobi order; it balances, so the MPC runs in the timed "
                       "part) in every engine; rtf: our master on the scenario with its signals, Gauss-Seidel"),
        "machine": {"cpu": cpu_model(), "pinned_cpu": cpu, "python": platform.python_version(),
                    "platform": platform.platform()},
    })
    # agreement of the engines' final states (same system, same FMUs)
    fin = {k: v.get("final") for k, v in eng[main].items() if v.get("final")}
    if "ours_ssp" in fin:
        s["final_state_diff_vs_ours_ssp"] = {
            k: max(abs(v[c] - fin["ours_ssp"][c]) for c in v if c in fin["ours_ssp"]) for k, v in fin.items()
            if k not in ("ours_ssp", "ours") and v}
    d = s.get("final_state_diff_vs_ours_ssp", {})
    if d.get("fmpy_ssp"):
        notes.append(f"fmpy.ssp's final state differs from ours by {d['fmpy_ssp']:.2g} rad (libcosim's by "
                     f"{d.get('libcosim', float('nan')):.2g}): fmpy.ssp sets every connector to 0 before its "
                     "first step instead of exchanging the initial outputs, so its controller's first sample "
                     "sees theta = alpha = 0")
    targets = {}
    for name, (op, goal) in TARGETS.items():
        v = s.get(name)
        met = None if v is None else (v >= goal if op == ">=" else v <= goal)
        targets[name] = {"target": f"{op} {goal:g}", "value": v, "met": met}
    s["targets"] = targets
    s["notes"] = notes + explain(s)
    return s


def explain(s: dict) -> list[str]:
    """What bounds each missed target, from the measured numbers."""
    notes = []
    t = s["targets"]
    ours = s["engines"].get("ours", {})
    fmu, plant = ours.get("controller_doStep") or {}, ours.get("plant_doStep") or {}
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
