"""``run_bench``: every engine on the same FMUs, each run in its own process, best of ``repeat``."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import UserError
from .child import spawn
from .engines import ecos_unavailable
from .summary import summarize

TIMED = ("ours", "ours_lean")  # on the scenario as it is
ENGINES = ("ours", "ours_lean", "ours_ssp", "floor", "libcosim", "fmpy_ssp", "ecos")  # the others: the SSP system


def single_threaded(ssp: Path) -> Path:
    """``ssp`` with ``numWorkerThreads="0"`` on its OSP fixed-step algorithm (unless it says how many):
    libcosim then steps the FMUs in its own thread, its best on two FMUs pinned to one CPU."""
    import re
    import zipfile

    with zipfile.ZipFile(ssp) as z:
        items = {n: z.read(n) for n in z.namelist()}
    ssd = items["SystemStructure.ssd"].decode()
    if "numWorkerThreads" not in ssd:
        ssd = re.sub(r"<((?:\w+:)?FixedStepAlgorithm)\b", r'<\1 numWorkerThreads="0"', ssd, count=1)
        items["SystemStructure.ssd"] = ssd.encode()
        with zipfile.ZipFile(ssp, "w", zipfile.ZIP_DEFLATED) as z:
            for n, data in items.items():
                z.writestr(n, data)
    return ssp


def _check(scenario, duration, overrides, cpu, repeat, controllers, out: Path):
    from .. import scenario as scenario_mod

    if repeat < 1:
        raise UserError(f"--repeat must be >= 1, got {repeat}")
    if cpu is not None and not hasattr(os, "sched_getaffinity"):
        raise UserError(f"--cpu {cpu}: pinning to a CPU is not supported on this platform")
    if cpu is not None and cpu not in os.sched_getaffinity(0):
        allowed = ", ".join(map(str, sorted(os.sched_getaffinity(0))))
        raise UserError(f"--cpu {cpu}: not a CPU this process may run on (available: {allowed})")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise UserError(f"--duration must be > 0, got {duration!r}")
    for c in controllers:
        if c not in ("native", "python"):
            raise UserError(f"unknown controller {c!r} (native, python)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create the output folder {out}: {e.strerror}") from None
    if duration is not None:
        try:
            scenario_mod.steps_for(duration, scenario_mod.load(scenario, list(overrides)).step)
        except UserError as e:
            raise UserError(f"--duration {duration:g}: {e}") from None


def _best(runs: list[dict]) -> dict:
    """The fastest successful run (with every run's total time), else the last failure."""
    ok = [x for x in runs if "error" not in x]
    if not ok:
        return runs[-1]
    per_step = [x["loop_s"] / x["steps"] * 1e6 for x in ok if x.get("loop_s") and x.get("steps")]
    return dict(min(ok, key=lambda x: x["total_s"]), repeats_total_s=[x["total_s"] for x in ok],
                repeats_loop_us_per_step=per_step)


def run_bench(out_dir: str | Path = "results/bench", *, scenario: str = "paper", duration: float | None = None,
              overrides=(), fmu_dir: str | Path = "build", auto_build: bool = True, cpu: int | None = None,
              repeat: int = 3, engines=ENGINES, log=print, controllers=("native", "python"),
              compare: str = "balance", throughputs: bool = True) -> dict:
    """Time each engine (``ours`` and ``ours_lean`` on ``scenario``, the others on the SSP system of the
    ``compare`` scenario) with each controller FMU, ``repeat`` runs each in rotating order, the fastest
    reported; write ``OUT_DIR/bench.json`` and return its contents.  ``ecos`` runs only where ecospy loads
    (else a note says why).  ``throughputs``: also the study's and a sweep's (:mod:`.throughput`).  A bad
    argument is a UserError."""
    from .. import scenario as scenario_mod
    from ..runner import resolve_fmus
    from ..ssp import export_ssp, python_fmu_host_env

    out = Path(out_dir)
    _check(scenario, duration, overrides, cpu, repeat, controllers, out)
    ov = list(overrides) + ([f"scenario.duration={duration!r}"] if duration is not None else [])
    scn, cmp_scn = scenario_mod.load(scenario, ov), scenario_mod.load(compare, ov)
    for sc in (scn, cmp_scn):
        if "controller" not in sc.instances or "plant" not in sc.instances:
            raise UserError(f"{sc.name}: the benchmark needs the instances 'controller' and 'plant'")
    if cpu is None and hasattr(os, "sched_getaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        cpu = cpus[-1] if cpus else None
    notes = []
    engines = list(engines)
    if "ecos" in engines and (why := ecos_unavailable()) is not None:
        engines.remove("ecos")
        notes.append(f"{why}: no ecos comparison")
    order = [e for e in engines if e in TIMED] + [e for e in engines if e not in TIMED]
    eng: dict[str, dict[str, dict]] = {}
    with tempfile.TemporaryDirectory(prefix="cosim_bench_") as tmp:
        work = Path(tmp)
        for ctl in controllers:
            paths = resolve_fmus(scn, fmu_dir, auto_build, controller=ctl)
            cmp_paths = resolve_fmus(cmp_scn, fmu_dir, auto_build, controller=ctl)
            ssp, ssp_notes = export_ssp(cmp_scn, cmp_paths, work / f"{cmp_scn.name}_{ctl}.ssp")
            ssp = single_threaded(ssp)
            notes += [f"SSP ({ctl}): {n}" for n in ssp_notes]
            base = {"overrides": ov, "step": scn.step, "cpu": cpu, "ssp": str(ssp),
                    "ssp_parameter_set": cmp_scn.name, "controller": ctl}
            spec = dict(base, scenario=str(scenario), duration=scn.duration,
                        fmus={n: str(Path(p).resolve()) for n, p in paths.items()})
            spec_cmp = dict(base, scenario=str(compare), duration=cmp_scn.duration,
                            fmus={n: str(Path(p).resolve()) for n, p in cmp_paths.items()})
            runs: dict[str, list[dict]] = {name: [] for name in order}
            for r in range(repeat):
                for name in order[r % len(order):] + order[:r % len(order)]:  # rotate: spread the noise
                    log(f"cosim bench: {ctl} controller, run {r + 1}/{repeat}: {name} ...")
                    env = python_fmu_host_env() if name in ("libcosim", "floor") and ctl == "python" else None
                    runs[name].append(spawn(name, spec if name in TIMED else spec_cmp, work, env))
            eng[ctl] = {name: _best(rs) for name, rs in runs.items()}
    summary = summarize(eng, scn=scn, cmp_scn=cmp_scn, repeat=repeat, cpu=cpu, notes=notes)
    if throughputs:
        from .throughput import study_throughput, sweep_throughput

        log("cosim bench: the study's closed loop, native and Python ...")
        summary["study"] = study_throughput(fmu_dir)
        log("cosim bench: a sweep of the comparison scenario, 1 and 2 workers ...")
        summary["sweep"] = sweep_throughput(compare, fmu_dir, work_dir=out)
    (out / "bench.json").write_text(json.dumps(summary, indent=2, allow_nan=False, default=_json_default) + "\n")
    return summary


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o))
