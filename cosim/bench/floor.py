"""The floor engine of ``cosim bench``: a minimal C host (``c/floor_host.c``) stepping the same two FMUs
on the same system as ``ours_ssp`` (its order, its start values), with nothing around the FMI calls,
so that every engine's time can be set against it (``floor_us_per_step``, ``ratio_vs_floor``)."""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

SOURCE = Path(__file__).with_name("c") / "floor_host.c"
PLANT_VRS = ("Vm", "theta", "alpha", "theta_true", "alpha_true")
CONTROLLER_VRS = ("theta", "alpha", "Vm")


def host() -> Path:
    """``floor_host``, compiled at install (:mod:`fmukit.installed`; BuildError when it is missing)."""
    from fmukit import installed

    return installed.path("floor_host")


def _start_values(scn, prefix: str, inst: str, variables: dict) -> list[str]:
    out = []
    for name, p in scn.instances[inst].parameters.items():
        v = variables[name]
        if v.type == "Real":
            out.append(f"{prefix}:{v.valueReference}={float(p.value)!r}")
        elif v.type in ("Integer", "Enumeration", "Boolean"):
            out.append(f"{prefix}I:{v.valueReference}={int(p.value)}")
        elif str(p.value) != (v.start or ""):
            raise RuntimeError(f"the floor host sets no String; {inst}.{name} = {p.value!r} is not its default")
    for sig in scn.signals.values():  # constant in the SSP system: its start value, as an input start value
        who, var = sig.target.split(".", 1)
        if who == inst:
            out.append(f"{prefix}:{variables[var].valueReference}={float(sig.evaluate([0.0])[0])!r}")
    return out


def floor(spec) -> dict:
    """The engine: the host on the SSP system of the comparison scenario (``ssp_equivalent``); its clock
    covers loading, instantiation, initialization, the steps and the teardown, not the extraction."""
    from fmpy import extract, platform

    from .. import scenario as scenario_mod
    from ..fmu_file import read_fmu_description
    from ..ssp import ssp_equivalent

    scn = ssp_equivalent(scenario_mod.load(spec["scenario"], spec["overrides"]))
    with tempfile.TemporaryDirectory(prefix="cosim_floor_") as tmp:
        exe = host()
        args = []
        mds = {}
        for inst in ("plant", "controller"):
            path = spec["fmus"][inst]
            md = read_fmu_description(path, inst)
            mds[inst] = {v.name: v for v in md.modelVariables}
            folder = extract(path, unzipdir=os.path.join(tmp, inst))
            lib = Path(folder) / "binaries" / platform / f"{md.coSimulation.modelIdentifier}.so"
            args += [str(lib), md.guid, Path(folder, "resources").as_uri()]
        vrs = [mds["plant"][n].valueReference for n in PLANT_VRS]
        vrs += [mds["controller"][n].valueReference for n in CONTROLLER_VRS]
        values = _start_values(scn, "P", "plant", mds["plant"]) + _start_values(scn, "C", "controller",
                                                                                 mds["controller"])
        steps = scenario_mod.steps_for(scn.duration, scn.step)
        t0 = time.perf_counter()
        r = subprocess.run([str(exe), scn.order, str(steps), repr(scn.step), *args, ",".join(map(str, vrs)), *values],
                           capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"floor host: {(r.stderr.strip().splitlines() or [f'exit {r.returncode}'])[-1]}")
    out = json.loads(r.stdout)
    return {"engine": "floor", "order": scn.order, "sim_time": steps * scn.step, **out, "process_wall_s": wall,
            "us_per_step": out["loop_s"] / steps * 1e6, "rtf": steps * scn.step / out["loop_s"],
            "note": "a C process: no Python, no recording; loop_s / steps is floor_us_per_step"}
