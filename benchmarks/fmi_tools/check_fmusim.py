"""Both controller FMUs in fmusim (Reference-FMUs, build_fmusim.sh) on recorded inputs: the Vm they
return must be the Python controller's on the same inputs, bit for bit.

    python benchmarks/fmi_tools/check_fmusim.py [--fmusim /work/tools/fmusim/bin/fmusim] [--fmu-dir build]
        [--duration 5] [--out results/fmi_tools]

The inputs (theta, alpha, theta_ref every 2 ms) come from `cosim run balance` (native controller,
Gauss-Seidel); fmusim sets them at each communication point t_k = k h (its times are k h, as the CSV's:
no interpolation happens) and records the outputs of doStep(t_k) at t_{k+1}.  The reference is
ihmpc_fmu's PendulumController stepped on the same rows, with the FMU's default parameters and
start_mode = 1 (the balance scenario).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

H = 0.002


def recorded_inputs(fmu_dir: Path, duration: float, out: Path) -> np.ndarray:
    """(time, theta, alpha, theta_ref) rows of a cosim run of the balance scenario."""
    run_dir = out / "balance_run"
    subprocess.run([sys.executable, "-m", "cosim", "run", "balance", "--fmu-dir", str(fmu_dir), "--out", str(run_dir),
                    "--no-figures", "--quiet", "--set", f"scenario.duration={duration}"], check=True)
    with open(run_dir / "result.csv") as f:
        rows = list(csv.DictReader(f))
    n = len(rows)
    data = np.array([[float(r["theta"]), float(r["alpha"]), float(r["theta_ref"])] for r in rows])
    return np.column_stack([np.arange(n) * H, data])  # k h, as fmusim computes its times


def reference_vm(inputs: np.ndarray) -> np.ndarray:
    from ihmpc_fmu.fmu.interface import make_controller, parameter_table

    values = {name: start for name, _t, start, _u, _d in parameter_table()}
    values["start_mode"] = 1
    ctrl = make_controller(values, {"start_mode"})
    return np.array([ctrl.step(float(th), float(al), float(ref)).Vm for _t, th, al, ref in inputs])


def run_fmusim(fmusim: str, fmu: Path, inputs: np.ndarray, out: Path) -> tuple[np.ndarray, str]:
    inp, res = out / f"{fmu.stem}_input.csv", out / f"{fmu.stem}_fmusim.csv"
    with open(inp, "w") as f:
        f.write('"time","theta","alpha","theta_ref"\n')
        for row in inputs:
            f.write(",".join(repr(float(x)) for x in row) + "\n")
    stop = float(inputs[-1, 0])
    cmd = [fmusim, "--interface-type", "cs", "--stop-time", repr(stop), "--output-interval", repr(H),
           "--start-value", "start_mode", "1", "--input-file", str(inp), "--output-variable", "Vm",
           "--output-file", str(res), str(fmu)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    if r.returncode != 0:
        raise RuntimeError(f"fmusim failed on {fmu.name} (exit {r.returncode}): {(r.stdout + r.stderr)[-1500:]}")
    with open(res) as f:
        rows = list(csv.reader(f))[1:]
    vm = np.array([float(r[1]) for r in rows])  # row j: time j h, the output of doStep(t_{j-1})
    return vm, " ".join(cmd)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmusim", default="/work/tools/fmusim/bin/fmusim")
    ap.add_argument("--fmu-dir", default="build")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--out", default="results/fmi_tools")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fmu_dir = Path(args.fmu_dir)
    inputs = recorded_inputs(fmu_dir, args.duration, out)
    ref = reference_vm(inputs)
    report = {}
    for name in ("IHMPCController.fmu", "IHMPCControllerPy.fmu"):
        vm, cmd = run_fmusim(args.fmusim, fmu_dir / name, inputs, out)
        theirs = vm[1:]  # the outputs after each step
        n = min(len(theirs), len(ref) - 1)  # fmusim stops at the last input row: no step from it
        same = int(np.sum(theirs[:n] == ref[:n]))
        diff = float(np.max(np.abs(theirs[:n] - ref[:n])))
        report[name] = {"samples": n, "bit_identical": same, "max_abs_diff_V": diff, "command": cmd}
        print(f"{name}: {same}/{n} samples of Vm bit-identical to the Python controller "
              f"(max |diff| {report[name]['max_abs_diff_V']:.3g} V)")
    (out / "fmusim.json").write_text(json.dumps(report, indent=2))
    return 0 if all(r["bit_identical"] == r["samples"] for r in report.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
