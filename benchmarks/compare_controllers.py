"""The IHMPC against its baselines on the same plants and the same test, in one run.

    python benchmarks/compare_controllers.py [--out docs/studies] [--plant nominal|mismatch|both]

Controllers (``ihmpc_fmu.blocks``): the IHMPC (``PendulumController`` with ``Tuning()``, started in
balance mode), the LQ-MPC + Kalman peer (``LQMPCBalance``: Qy = diag(1, 600), R = 0.098 on du, N = 20,
|du| <= 1 V, |u| <= 12 V) and the stock LQR (``LQRBalance``, |u| <= 12 V).  Plants: the nonlinear
SRV02 + ROTPEN model (``plant_fmu.model``) nominal, and with the full mismatch of
``benchmarks/study_tuning.py`` (``Mismatch.rig_like`` + 5e-3 N.m Coulomb + 0.1 V dead zone +
1.5 x Beq).  Test: released at alpha = 0.05 rad, from t = 1 s a +-20 deg square wave on theta of
period 5 s, 20 s, 2 ms; every run is ``cosim.closed_loop.simulate``.

Figures: max |alpha| after 1 s; theta IAE (true theta, whole run), deg s; the arm error at the end
of each level (``cosim.metrics.level_end_errors``, mean |theta - ref| over the last 0.1 s of a
level, levels from 1 s; the level the run cuts short is left out), min-max; and the effort over
t >= 5 s: Vm std, total variation of Vm per second, the fractions of samples at the move limit
(|du| = du_max) and at the input limit (|Vm| = u_max).  Writes ``OUT/controllers.json`` and
``OUT/controllers.md`` (the tables, from the JSON); README.md shows the table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from cosim.closed_loop import simulate
from cosim.metrics import level_end_errors
from cosim.signals import square_wave
from ihmpc_fmu.blocks import make_block
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

P = PendulumParameters.preset("srv02-rotpen")
X0 = (0.0, 0.05, 0.0, 0.0)
AMPLITUDE, PERIOD, START, DURATION = math.radians(20.0), 5.0, 1.0, 20.0
WINDOW, EFFORT_FROM = 0.1, 5.0
FULL = Mismatch.rig_like(P).replace(tau_coulomb=5e-3, V_deadzone=0.1, scales={"Beq": 1.5})
PLANTS = {"nominal": None, "mismatch": FULL}
#: label -> (block name, its move limit du_max or None, its input limit u_max), V
CONTROLLERS = {"IHMPC": ("ihmpc", 1.0, 12.0), "LQ-MPC + KF": ("lqmpc", 1.0, 12.0), "LQR": ("lqr", None, 12.0)}
SETUP = ("SRV02 + ROTPEN, nonlinear plant, dt 2 ms, alpha0 = 0.05 rad, +-20 deg square wave on theta from 1 s, "
         "period 5 s, 20 s; full mismatch = Mismatch.rig_like + 5e-3 N.m Coulomb + 0.1 V dead zone + 1.5 x Beq")
_AT_LIMIT = 1e-9  # V: a sample is at a limit when within this of it


def complete_level_errors(time, theta, ref) -> np.ndarray:
    """``level_end_errors`` of the levels from ``START`` on that the run does not cut short (rad)."""
    last_change = np.flatnonzero(np.diff(ref) != 0)[-1] + 1
    keep = slice(0, last_change)
    return level_end_errors(time[keep], theta[keep], ref[keep], WINDOW, start=START)


def figures(r: dict, du_max: float | None, u_max: float) -> dict:
    """The comparison's figures of one run (degrees, deg s, V, V/s, fractions)."""
    t, dt = r["time"], float(r["time"][1] - r["time"][0])
    err = np.abs(r["theta_true"] - r["theta_ref"])
    levels = np.degrees(complete_level_errors(t, r["theta_true"], r["theta_ref"]))
    late = t >= EFFORT_FROM
    vm, du = r["Vm"][late], r["du"][late]
    return {
        "alpha_max_deg": math.degrees(float(np.max(np.abs(r["alpha_true"][t >= START])))),
        "theta_iae_deg_s": math.degrees(float(err.sum() * dt)),
        "level_end_deg": [round(float(v), 4) for v in levels],
        "level_end_min_deg": float(levels.min()), "level_end_max_deg": float(levels.max()),
        "vm_std": float(np.std(vm)),
        "vm_tv_per_s": float(np.abs(np.diff(vm)).sum() / (t[late][-1] - t[late][0])),
        "at_du_limit": None if du_max is None else float(np.mean(np.abs(du) >= du_max - _AT_LIMIT)),
        "at_u_limit": float(np.mean(np.abs(vm) >= u_max - _AT_LIMIT)),
        "max_abs_du": float(np.max(np.abs(r["du"][1:]))), "max_abs_vm": float(np.max(np.abs(r["Vm"]))),
        "qp_failures": int(np.sum(r["qp_status"] > 0)),
    }


def run(plants) -> dict:
    ref = square_wave(AMPLITUDE, PERIOD, start=START)
    out = {}
    for plant in plants:
        for label, (name, du_max, u_max) in CONTROLLERS.items():
            r = simulate(P, DURATION, controller=make_block(name, P), x0=X0, theta_ref=ref, mismatch=PLANTS[plant])
            if len(r["time"]) < round(DURATION / 0.002):
                raise RuntimeError(f"{label} on the {plant} plant stopped early")
            out.setdefault(plant, {})[label] = figures(r, du_max, u_max)
            print(f"  {plant:8s} {label:12s} done", file=sys.stderr)
    return out


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


ACCURACY = (("max \\|alpha\\| after 1 s", lambda f: f"{f['alpha_max_deg']:.2f} deg"),
            ("theta IAE", lambda f: f"{f['theta_iae_deg_s']:.0f} deg s"),
            ("arm error at the end of each level",
             lambda f: f"{f['level_end_min_deg']:.2f}-{f['level_end_max_deg']:.2f} deg"))
EFFORT = (("Vm std", lambda f: f"{f['vm_std']:.2f} V"),
          ("total variation of Vm", lambda f: f"{f['vm_tv_per_s']:.0f} V/s"),
          ("samples at the du limit", lambda f: _pct(f["at_du_limit"])),
          ("samples at the u limit", lambda f: _pct(f["at_u_limit"])))


def _table(results: dict, heading: str, rows) -> list[str]:
    labels = list(CONTROLLERS)
    lines = [f"| plant | {heading} | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    for plant, by in results.items():
        for title, fmt in rows:
            lines.append(f"| {plant} | {title} | " + " | ".join(fmt(by[c]) for c in labels) + " |")
    return lines


def tables(results: dict) -> list[str]:
    """The issue's table, then the effort figures (markdown lines)."""
    return _table(results, "metric", ACCURACY) + [""] + _table(results, f"effort, t >= {EFFORT_FROM:g} s", EFFORT)


def markdown(results: dict) -> str:
    text = ["# The IHMPC and its baselines (`benchmarks/compare_controllers.py`)", "",
            f"Setup: {SETUP}.  IHMPC = `PendulumController` with `Tuning()`; LQ-MPC + KF = `LQMPCBalance` "
            "(N = 20, Qy = diag(1, 600), R = 0.098 on du, Riccati terminal cost, |du| <= 1 V, |u| <= 12 V, "
            "steady-state Kalman filter, no integral action); LQR = `LQRBalance` (no move limit: its du column "
            "is '-').  Generated from `controllers.json`; do not edit.", "", *tables(results), "",
            "Arm error at the end of each level (deg, levels from 1 s in time order):", ""]
    for plant, by in results.items():
        for label, f in by.items():
            text.append(f"- {plant}, {label}: " + ", ".join(f"{v:.2f}" for v in f["level_end_deg"]))
    return "\n".join(text) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "studies")
    ap.add_argument("--plant", choices=("nominal", "mismatch", "both"), default="both")
    args = ap.parse_args(argv)
    plants = list(PLANTS) if args.plant == "both" else [args.plant]
    results = run(plants)
    print("\n".join(tables(results)))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "controllers.json").write_text(json.dumps({"setup": SETUP, "results": results}, indent=1) + "\n")
    (args.out / "controllers.md").write_text(markdown(results))
    print(f"wrote {args.out / 'controllers.json'}, {args.out / 'controllers.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
