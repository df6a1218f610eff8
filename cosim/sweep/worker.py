"""The work of one sweep point, in a worker process (local pool or Dask): one full
co-simulation of the scenario with the point's overrides, reduced to its metrics (cosim.metrics)."""

from __future__ import annotations

import hashlib
import os
import signal
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import scenario as scenario_mod
from ..errors import SimulationError, UserError
from ..metrics import REQUIRED, run_metrics

FMU_CACHE = Path(tempfile.gettempdir()) / f"cosim-sweep-fmus-{os.getuid() if hasattr(os, 'getuid') else 0}"
WORKER_STOP_TIMEOUT = 10.0  # s a worker is given to end its point after SIGTERM before it is killed
_WORKER_STOP: list[str] = []  # set by SIGTERM in a local worker; polled by the master once per step


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def materialize(fmus: dict, blobs: dict | None) -> dict[str, Path]:
    """instance -> FMU path on this machine: the parent's path (local pool), or the shipped bytes
    written once to a folder keyed by their hash (Dask)."""
    out = {}
    for inst, f in fmus.items():
        if blobs is None:
            out[inst] = Path(f["path"])
            continue
        d = FMU_CACHE / f["sha"]
        p = d / f["name"]
        if not (p.is_file() and p.stat().st_size == len(blobs[f["sha"]])):
            d.mkdir(parents=True, exist_ok=True)
            part = d / f"{f['name']}.{os.getpid()}.part"
            part.write_bytes(blobs[f["sha"]])
            os.replace(part, p)
        out[inst] = p
    return out


def one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text if isinstance(e, UserError | SimulationError) and text else f"{type(e).__name__}: {text}"


def failed_metrics(error: str) -> dict:
    """The metrics of a point that produced no rows."""
    return run_metrics({c: np.zeros(0) for c in ("time", *REQUIRED)}, 0.002, None, error=error)


_KEPT: dict[tuple[str, str], object] = {}  # (instance, FMU file) -> its unit, kept across the worker's points


def _kept_units(paths: dict[str, Path]) -> dict:
    """A unit per instance whose FMU may be reset between points (:class:`cosim.units.FMUUnit` ``keep``):
    the project's native FMUs, which implement ``fmi2Reset`` as a fresh instance; a point that sets
    structural values runs another file (a variant), so another instance.  Other FMUs (the Python
    controller, a user's) are loaded afresh for every point."""
    from ..fmus import CONTROLLER_PY_FMU, PLANT_FMU
    from ..units import FMUUnit, release_at_exit

    out = {}
    for inst, path in paths.items():
        name = Path(path).name
        if name == PLANT_FMU or (name.startswith("IHMPCController") and name != CONTROLLER_PY_FMU):
            key = (inst, str(path))
            if key not in _KEPT:
                _KEPT[key] = FMUUnit(inst, path, keep=True)
                release_at_exit(_KEPT[key])
            out[inst] = _KEPT[key]
    return out


def run_point(task: dict, blobs: dict | None = None) -> dict:
    """Run one point (in a worker process): returns {"id", "key", "metrics", "error", "infra"}.
    Never raises for a failing simulation: the error is in the result."""
    from ..master import build_master
    from ..results import run_limits

    t0 = time.perf_counter()
    error, infra = None, False
    metrics = None
    try:
        paths = materialize(task["fmus"], blobs)
        scn = scenario_mod.from_dict(task["raw"], Path(task["source"]), task["base"] + task["overrides"])
        # record only what the metrics use: each recorded controller output is read from Python every step
        scn.record = {c: r for c, r in scn.record.items() if c in (*REQUIRED, "qp_status")}
        master = build_master(scn, paths, units=_kept_units(paths) if task.get("reuse", True) else None)
        res = master.run(scn.duration, stop=lambda: bool(_WORKER_STOP))
        if res.interrupted:
            error, infra = "interrupted", True
        elif res.error is not None:
            error = one_line(res.error)
        metrics = run_metrics(res, res.step, scn, order=res.order, error=error, transient=task["transient"],
                              fall_angle=task["fall_angle"], limits=run_limits(scn, master))
    except KeyboardInterrupt:
        error, infra = "interrupted", True
    except Exception as e:  # noqa: BLE001 - a failing point is recorded, not fatal
        error = one_line(e)
    if metrics is None:
        metrics = failed_metrics(error or "no result")
    wall = time.perf_counter() - t0
    metrics["wall_time"] = wall
    metrics["rtf"] = (metrics.get("sim_time") or 0.0) / wall if wall > 0 else None
    return {"id": task["id"], "key": task["key"], "metrics": metrics, "error": error, "infra": infra,
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


def warm_up() -> None:
    """Import what a point needs (the master, fmpy, the metrics' controller limits), while the parent
    still checks the points."""
    from fmpy import fmi2  # noqa: F401

    from ihmpc_fmu import blocks  # noqa: F401 - run_limits: the balance laws' limits

    from .. import master, results  # noqa: F401


def worker_init() -> None:
    """A terminal's Ctrl-C reaches the whole process group: the workers ignore it and leave it to
    the parent (the interrupt would otherwise land in the FMU and fail the point).  The parent
    stops them with SIGTERM, which only sets a flag: the point ends after its current step."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, _frame: _WORKER_STOP.append(signal.Signals(signum).name))
