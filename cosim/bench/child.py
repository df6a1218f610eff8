"""One engine run in a fresh child process, pinned to one CPU (``python -m cosim.bench.child ENGINE
SPEC.json OUT.json``).  The process loads what its engine uses and nothing else: with the Python
controller FMU, its imports (numpy, scipy, piqp, daqp) are done before any clock starts, so that no
engine pays them; with the native one, none of them (ecos then runs without numpy)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

# the Python controller FMU's imports (python-control only for the LQR baseline: not in a benchmark run)
PYTHON_CONTROLLER = ("numpy", "scipy", "scipy.linalg", "piqp", "daqp")
# each engine's own libraries (its import of its engine module loads the rest before its clock starts)
PRELOAD = {"ours": ("numpy", "fmpy.fmi2", "lxml.etree"), "ours_lean": ("numpy", "fmpy.fmi2", "lxml.etree"),
           "ours_ssp": ("numpy", "fmpy.fmi2", "lxml.etree"), "fmpy_ssp": ("numpy", "fmpy.fmi2", "lxml.etree"),
           "libcosim": ("numpy", "libcosimpy.CosimExecution"), "ecos": ("ecospy",), "floor": ("fmpy",)}
WATCHED = ("numpy", "scipy", "piqp", "daqp", "control", "fmpy", "lxml", "libcosimpy", "ecospy", "matplotlib")
SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _pin(cpu: int | None) -> None:
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass


def main(argv) -> int:
    from .engines import ENGINES

    engine, spec_path, out_path = argv
    spec = json.loads(Path(spec_path).read_text())
    _pin(spec.get("cpu"))
    wanted = PRELOAD.get(engine, ()) + (PYTHON_CONTROLLER if spec.get("controller") == "python" else ())
    for m in wanted:
        try:
            __import__(m)
        except ImportError:
            pass
    res = ENGINES[engine](spec)
    res["modules"] = sorted({m.split(".")[0] for m in sys.modules} & set(WATCHED))  # what the process loaded
    Path(out_path).write_text(json.dumps(res, indent=1))
    return 0


def spawn(engine: str, spec: dict, work: Path, env: dict | None = None, timeout: float = 1200.0) -> dict:
    """Run ``engine`` on ``spec`` in a child process; its result, or ``{"engine", "error"}`` with the
    child's last line of output."""
    sp = work / f"spec_{engine}.json"
    sp.write_text(json.dumps(spec))
    op = work / f"out_{engine}.json"
    op.unlink(missing_ok=True)
    e = dict(os.environ if env is None else env)
    e.update({k: v for k, v in SINGLE_THREAD.items() if k not in e})
    try:
        r = subprocess.run([sys.executable, "-m", "cosim.bench.child", engine, str(sp), str(op)],
                           capture_output=True, text=True, timeout=timeout, env=e)
    except subprocess.TimeoutExpired:
        return {"engine": engine, "error": f"timed out after {timeout:g} s"}
    if r.returncode != 0 or not op.is_file():
        lines = [ln for ln in (r.stderr or r.stdout).strip().splitlines() if ln.strip()]
        return {"engine": engine, "error": (lines[-1] if lines else f"exit {r.returncode}")[:500]}
    return json.loads(op.read_text())


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
