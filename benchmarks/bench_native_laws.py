"""Per-step time of each balance law in the native controller FMU against the Python controller FMU.

For each law (``controller.balance`` = ihmpc, lqmpc, lqr) our master runs the ``balance`` scenario with the
native FMU and with the Python FMU, alternately, ``--rounds`` times; each run's figure is the median doStep
wall time of the controller (``Result.step_times``).  Prints, per law, the median over the rounds of each
and their ratio (Python / native), measured in this one script.

    python benchmarks/bench_native_laws.py [--fmu-dir build] [--duration 2] [--rounds 5] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from cosim import api

LAWS = ("ihmpc", "lqmpc", "lqr")


def step_us(law: str, controller: str, fmu_dir: str, duration: float) -> float:
    res, _ = api.run("balance", overrides=[f"controller.balance={law}", f"scenario.duration={duration}"],
                     fmu_dir=fmu_dir, controller=controller, figures=False)
    if res.error:
        raise RuntimeError(f"{law} / {controller}: {res.error}")
    return 1e6 * float(np.median(res.step_times["controller"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu-dir", default="build")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    out = {}
    for law in LAWS:
        runs = {"native": [], "python": []}
        for _ in range(a.rounds):
            for which in runs:
                runs[which].append(step_us(law, which, a.fmu_dir, a.duration))
        nat, py = float(np.median(runs["native"])), float(np.median(runs["python"]))
        out[law] = {"native_us": nat, "python_us": py, "ratio": py / nat}
        print(f"{law:6s} native {nat:8.2f} us/step   python {py:8.2f} us/step   python/native {py / nat:6.1f}x")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
