"""The exported SSPs of `paper` and `balance`, unchanged, in every SSP engine installed here, with
the figures docs/fmi-tools.md quotes: catch time, |alpha| after the catch, the stop time reached.

    python benchmarks/fmi_tools/run_engines.py [--fmu-dir build] [--out results/fmi_tools]
        [--omsimulator /work/tools/omsimulator/bin/OMSimulator] [--set controller.io_delay=1]

Engines: ours (`cosim run` on the system the SSP expresses, Jacobi: cosim.ssp.ssp_equivalent),
libcosim (libcosimpy), ecos (ecospy; its bindings applied by the parameter set's name), fmpy.ssp
(bindings passed as parameter_set), OMSimulator (its command line on the .ssp, when built with
build_omsimulator.sh).  An engine that is not installed is listed as skipped.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REFS = ["controller.mode", "plant.alpha_true"]


def figures(t: np.ndarray, mode: np.ndarray, alpha: np.ndarray, start_mode: int) -> dict:
    """catch time (first sample in balance after swinging; 0 when it starts balancing), the largest
    |alpha| after the catch and after catch + 3 s (deg, wrapped about upright), the last time."""
    deg = np.degrees(np.abs((alpha + np.pi) % (2 * np.pi) - np.pi))
    caught = np.flatnonzero(mode == 1)
    if caught.size == 0:
        return {"catch_s": None, "t_end_s": float(t[-1]), "steps": int(t.size)}
    k = caught[0]
    tc = 0.0 if start_mode == 1 else float(t[k])
    return {"catch_s": round(tc, 6), "balanced_to_end": bool(np.all(mode[k:] == 1)),
            "max_alpha_after_catch_deg": round(float(deg[k:].max()), 3),
            "max_alpha_after_catch_plus_3s_deg": (round(float(deg[t > t[k] + 3.0].max()), 3)
                                                  if t[-1] > t[k] + 3 else None),
            "t_end_s": float(t[-1]), "steps": int(t.size)}


def run_ours(name: str, sets: list[str], fmu_dir: Path):
    from cosim import scenario as scenario_mod
    from cosim.runner import run_scenario
    from cosim.ssp import ssp_equivalent

    scn = ssp_equivalent(scenario_mod.load(name, sets))
    scn.record = {"mode": "controller.mode", "alpha_true": "plant.alpha_true"}
    res, _ = run_scenario(scn, None, fmu_dir=fmu_dir)
    if res.error is not None:
        raise RuntimeError(str(res.error))
    return res["time"][1:], res["mode"][1:], res["alpha_true"][1:]


def run_omsimulator(exe: str, ssp: Path, stop: float, out: Path):
    work = out / f"oms_{ssp.stem}"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    result = work / "result.csv"
    cmd = [exe, str(ssp.resolve()), f"--stopTime={stop!r}", f"--resultFile={result}", f"--tempDir={work / 'tmp'}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=3600, cwd=work)
    log = (r.stdout + r.stderr).strip()
    (work / "log.txt").write_text(log + "\n")
    if r.returncode != 0 or not result.is_file():
        raise RuntimeError(f"OMSimulator exit {r.returncode}: {log[-1500:]}")
    t, mode, alpha = _oms_columns(result)
    errors = [line for line in log.splitlines() if "error" in line.lower()]
    return t, mode, alpha, errors, " ".join(cmd)


def run_omsimulator_fmus(exe: str, fmu_dir: Path, controller: str, stop: float, out: Path):
    """Both FMUs loaded and connected by hand (omsimulator_fmus.lua), their own start values."""
    work = out / f"oms_fmus_{Path(controller).stem}"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    for name in ("RotaryPendulum.fmu", controller):
        (work / name).symlink_to((fmu_dir / name).resolve())
    script = Path(__file__).with_name("omsimulator_fmus.lua")
    env = {**os.environ, "CONTROLLER": controller, "STOP": repr(stop), "RESULT": "result.csv"}
    r = subprocess.run([exe, str(script)], capture_output=True, text=True, timeout=3600, cwd=work, env=env)
    log = (r.stdout + r.stderr).strip()
    (work / "log.txt").write_text(log + "\n")
    if r.returncode != 0 or not (work / "result.csv").is_file():
        raise RuntimeError(f"OMSimulator exit {r.returncode}: {log[-1500:]}")
    t, mode, alpha = _oms_columns(work / "result.csv")
    errors = [line for line in log.splitlines() if "error" in line.lower()]
    return t, mode, alpha, errors, f"cd {work} && CONTROLLER={controller} STOP={stop!r} {exe} {script}"


def _oms_columns(path: Path):
    with open(path) as f:
        rows = list(csv.reader(f))
    col = {".".join(h.strip().split(".")[-2:]): i for i, h in enumerate(rows[0])}
    data = np.array([[float(x) for x in row] for row in rows[1:]])
    keep = data[:, 0] > 0  # the row at t = 0 holds the initial values
    return data[keep, 0], data[keep, col["controller.mode"]], data[keep, col["plant.alpha_true"]]


def _picked(t, values):
    return t, values[REFS[0]], values[REFS[1]]


def _fmpy_picked(r, step=0.002):
    # fmpy.ssp labels the values after the step from t with t
    return r["time"] + step, r["controller.mode"], r["plant.alpha_true"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu-dir", default="build")
    ap.add_argument("--out", default="results/fmi_tools")
    ap.add_argument("--omsimulator", default="/work/tools/omsimulator/bin/OMSimulator")
    ap.add_argument("--set", action="append", default=[], help="an override for both scenarios")
    ap.add_argument("--scenarios", default="paper,balance")
    args = ap.parse_args(argv)
    from cosim import api
    from cosim import scenario as scenario_mod
    from cosim.ssp import run_ecos, run_libcosim, simulate_fmpy

    out, fmu_dir = Path(args.out), Path(args.fmu_dir)
    out.mkdir(parents=True, exist_ok=True)
    report: dict = {}
    for name in args.scenarios.split(","):
        scn = scenario_mod.load(name, args.set)
        stop = scn.duration
        start_mode = int(scn.instances["controller"].parameters["start_mode"].value)
        ssp, _notes = api.ssp(name, out=out / f"{name}.ssp", overrides=args.set, fmu_dir=fmu_dir)
        engines = {
            "ours (Jacobi)": lambda name=name: run_ours(name, args.set, fmu_dir),
            "libcosim": lambda ssp=ssp, stop=stop, name=name: _picked(
                *run_libcosim(ssp, stop, REFS, out / f"{name}_libcosim.npz")),
            "ecos": lambda ssp=ssp, stop=stop, name=name: _picked(*run_ecos(ssp, stop, REFS, out / f"{name}_ecos.npz")),
            "fmpy.ssp": lambda ssp=ssp, stop=stop: _fmpy_picked(simulate_fmpy(ssp, stop)),
        }
        if os.access(args.omsimulator, os.X_OK):
            engines["OMSimulator"] = lambda ssp=ssp, stop=stop: run_omsimulator(args.omsimulator, ssp, stop, out)
        report[name] = {}
        for engine, run in engines.items():
            t0 = time.perf_counter()
            try:
                got = run()
            except ImportError as e:
                report[name][engine] = {"skipped": str(e)}
                continue
            except Exception as e:  # noqa: BLE001 - an engine's failure is a result here
                report[name][engine] = {"failed": str(e)[-800:]}
                print(f"{name} / {engine}: failed: {str(e)[-300:]}")
                continue
            t, mode, alpha = got[:3]
            row = figures(np.asarray(t), np.asarray(mode), np.asarray(alpha), start_mode)
            row["wall_s"] = round(time.perf_counter() - t0, 1)
            if len(got) > 3:
                row["errors_logged"], row["command"] = got[3], got[4]
            report[name][engine] = row
            print(f"{name} / {engine}: {row}")
    if os.access(args.omsimulator, os.X_OK):  # both FMUs by hand: their start values (swing-up from hanging)
        report["fmus_by_hand_23s"] = {}
        for controller in ("IHMPCController.fmu", "IHMPCControllerPy.fmu"):
            try:
                got = run_omsimulator_fmus(args.omsimulator, fmu_dir, controller, 23.0, out)
            except Exception as e:  # noqa: BLE001
                report["fmus_by_hand_23s"][controller] = {"failed": str(e)[-800:]}
                continue
            row = figures(*got[:3], start_mode=0)
            row["errors_logged"], row["command"] = got[3], got[4]
            report["fmus_by_hand_23s"][controller] = row
            print(f"OMSimulator, FMUs by hand / {controller}: {row}")
    (out / "engines.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'engines.json'} (machine shared with other jobs: wall times are not speed figures)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
