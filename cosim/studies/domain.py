"""The domain of attraction in balance mode: from which initial pendulum states each controller
catches and holds the pendulum, under which input limits.

Each point is one run of :func:`cosim.closed_loop.simulate` on the nominal plant (SRV02 + ROTPEN,
no mismatch, no noise: deterministic) from ``x0 = (0, alpha0, 0, alpha_dot0)``, the controller in
balance mode from the first sample.  Every block's velocity estimator starts at rest: no controller
knows ``alpha_dot0`` at its first sample (the same for all).  A point is *held* (:func:`classify`)
when |alpha| < 20 deg at every sample of the run and |alpha| <= 2 deg over its last 0.5 s.

The work is split in tasks of one grid row (one alpha_dot0, every alpha0) for one controller and
one pair of limits; they run on the sweep's executors (:mod:`cosim.sweep.executors`: a local spawn
pool or a Dask cluster) from :func:`.domain_run.run_domain`, which writes the files of
:mod:`.domain_report`.
"""

from __future__ import annotations

import hashlib
import json
import math
import signal
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import UserError
from .controllers import BLOCKS, PRESET

ALPHA0_RANGE_DEG = (-30.0, 30.0)
ALPHA_DOT0_RANGE = (-6.0, 6.0)  # rad/s
HOLD_ANGLE = math.radians(20.0)  # |alpha| must stay below it (the supervisor's catch angle)
SETTLE_ANGLE = math.radians(2.0)  # ... and end within it
END_WINDOW = 0.5  # s: "the end" of a run
DT = 0.002  # s: the sample time of every block (the tuning's Ts) and the FMUs' step


@dataclass(frozen=True)
class Outcome:
    """One point's classification.  ``left_time``: the first time |alpha| >= 20 deg (None: never);
    ``end_alpha``: max |alpha| over the last ``END_WINDOW`` s (rad; None if the run ended early);
    ``peak_u``: max |Vm| (V); ``first_qp_status``: the controller's QP status at the first sample
    (-1 no QP, 0 solved, > 0 no optimum: e.g. 18 = piqp found it infeasible, safe fallback move)."""

    held: bool
    left_time: float | None
    end_alpha: float | None
    peak_u: float
    first_qp_status: int

    @property
    def first_qp_failed(self) -> bool:
        return self.first_qp_status > 0


def classify(run: dict, duration: float, dt: float, *, hold_angle: float = HOLD_ANGLE,
             settle_angle: float = SETTLE_ANGLE, end_window: float = END_WINDOW) -> Outcome:
    """Classify a run of :func:`cosim.closed_loop.simulate` (``time``, ``alpha_true``, ``Vm``,
    ``qp_status``) meant to last ``duration`` s at ``dt``.  A run with fewer samples was stopped
    because |alpha| passed ``hold_angle`` at the sample after its last one."""
    t = np.asarray(run["time"], dtype=float)
    n_planned = int(round(duration / dt))
    alpha = np.asarray(run["alpha_true"], dtype=float)
    alpha = np.abs(alpha - 2 * math.pi * np.round(alpha / (2 * math.pi)))  # from upright; exact within a turn
    over = np.flatnonzero(alpha >= hold_angle)
    stopped = t.size < n_planned
    left = float(t[over[0]]) if over.size else (t.size * dt if stopped else None)
    end_alpha = None
    if not stopped:
        end_alpha = float(alpha[t >= duration - end_window - 1e-9 * dt].max())
    held = left is None and end_alpha is not None and end_alpha <= settle_angle
    vm = np.asarray(run["Vm"], dtype=float)
    status = np.asarray(run["qp_status"])
    return Outcome(held=bool(held), left_time=left, end_alpha=end_alpha,
                   peak_u=float(np.abs(vm).max()) if vm.size else 0.0,
                   first_qp_status=int(status[0]) if status.size else -1)


# ---------------------------------------------------------------- the grid and the tasks
@dataclass
class DomainSettings:
    """The study's grid and cases.  ``size`` points per axis at the main limits (:meth:`main`),
    ``limits_size`` (default ``size``) at the other pairs of limits (the small multiples)."""

    size: int = 41
    du_max: tuple = (0.5, 1.0, 2.0)
    u_max: tuple = (12.0, 5.0)
    controllers: tuple = tuple(BLOCKS)
    duration: float = 5.0
    limits_size: int | None = None

    def check(self) -> None:
        for name, n in (("--size", self.size), ("--limits-size", self.limits_size)):
            if n is not None and (isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 401):
                raise UserError(f"{name} must be an integer in [2, 401], got {n!r}")
        for name, values in (("--du-max", self.du_max), ("--u-max", self.u_max)):
            if not values or not all(math.isfinite(v) and v > 0 for v in values):
                raise UserError(f"{name} must be limits > 0 V, got {','.join(map(str, values)) or 'none'}")
            if len(set(values)) != len(values):
                raise UserError(f"{name} lists a limit twice: {','.join(f'{v:g}' for v in values)}")
        unknown = [c for c in self.controllers if c not in BLOCKS]
        if unknown or not self.controllers or len(set(self.controllers)) != len(self.controllers):
            raise UserError(f"--controllers: {','.join(self.controllers) or 'none'}: give distinct names "
                            f"of {', '.join(BLOCKS)}")
        if not (math.isfinite(self.duration) and END_WINDOW < self.duration <= 600):
            raise UserError(f"--duration must be in ({END_WINDOW:g}, 600] s, got {self.duration!r}")

    def main(self) -> tuple[float, float]:
        """The main limits (``domain.png``): |du| <= 1 V and |u| <= 12 V (the chapter's Table 1)
        when studied, else the first given."""
        return (1.0 if 1.0 in self.du_max else self.du_max[0]), (12.0 if 12.0 in self.u_max else self.u_max[0])

    def grid_size(self, du: float | None, u: float) -> int:
        """Points per axis of a case (``du`` None: a block without a move limit)."""
        main_du, main_u = self.main()
        return self.size if u == main_u and du in (None, main_du) or self.limits_size is None else self.limits_size

    @staticmethod
    def alpha0_deg(n: int) -> np.ndarray:
        return np.linspace(*ALPHA0_RANGE_DEG, n)

    @staticmethod
    def alpha_dot0(n: int) -> np.ndarray:
        return np.linspace(*ALPHA_DOT0_RANGE, n)

    @staticmethod
    def cell_area(n: int) -> float:
        """deg x rad/s of one point of an n x n grid."""
        return float(np.diff(ALPHA0_RANGE_DEG)[0] * np.diff(ALPHA_DOT0_RANGE)[0]) / (n - 1) ** 2

    def cases(self) -> list[tuple[str, float | None, float]]:
        """(controller, du_max or None, u_max) of every run of the grid, the main limits first."""
        out = []
        for c in self.controllers:
            dus = self.du_max if BLOCKS[c].rate_limited else (None,)
            out += [(c, du, u) for du in dus for u in self.u_max]
        main_du, main_u = self.main()
        return sorted(out, key=lambda k: not (k[2] == main_u and k[1] in (None, main_du)))


def _task_id(controller: str, du: float | None, u: float, row: int) -> str:
    return f"{controller}_du{'-' if du is None else f'{du:g}'}_u{u:g}_r{row:03d}"


def code_fingerprint() -> str:
    """SHA-256 (16 hex) of the controller library's and the plant model's sources: a finished task of
    an older controller (another ``Tuning()``, another law) is not resumed as if it were this one's."""
    from pathlib import Path

    import ihmpc_fmu
    import plant_fmu

    h = hashlib.sha256()
    for pkg in (ihmpc_fmu, plant_fmu):
        root = Path(pkg.__file__).parent
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def make_tasks(s: DomainSettings) -> list[dict]:
    tasks = []
    code = code_fingerprint()
    for c, du, u in s.cases():
        n = s.grid_size(du, u)
        a0, ad0 = s.alpha0_deg(n).tolist(), s.alpha_dot0(n).tolist()
        for j, w in enumerate(ad0):
            t = {"controller": c, "du_max": du, "u_max": u, "duration": s.duration, "alpha_dot0": w,
                 "alpha0_deg": a0, "row": j}
            key = hashlib.sha256(json.dumps({**t, "code": code}, sort_keys=True).encode()).hexdigest()[:16]
            tasks.append({**t, "id": _task_id(c, du, u, j), "key": key})
    return tasks


_LOOPS: dict = {}  # (law, FMU files) -> the worker's loop, its FMU instances kept across tasks


def _loop(law: str, paths: dict):
    from ..units import release_at_exit
    from .loop import PlantLoop, StudyLoop

    key = (law, *(str(p) for p in paths.values()))
    if key not in _LOOPS:
        _LOOPS[key] = (StudyLoop(paths["plant"], paths["controller"]) if paths.get("controller")
                       else PlantLoop(paths["plant"]))
        release_at_exit(_LOOPS[key])
    return _LOOPS[key]


def _run_point(task: dict, params, x0: tuple, du: float, paths: dict | None) -> dict:
    """One point's run: on the native FMUs when the task names them (:mod:`.loop`: the C loop, or the
    Python block against the plant FMU), else ``closed_loop.simulate`` (the Python reference)."""
    from cosim.closed_loop import simulate

    law, duration, u_max = task["controller"], task["duration"], task["u_max"]
    plant = {"alpha0": x0[1], "alpha_dot0": x0[3]}
    if paths is not None and paths.get("controller"):
        return _loop(law, paths).run(duration, plant, {"start_mode": 1, "du_max": du, "u_min": -u_max,
                                                       "u_max": u_max}, stop_angle=HOLD_ANGLE)
    block = BLOCKS[law].make(params, du, u_max)  # a fresh block: no state (warm start) from the last point
    if paths is not None:
        return _loop(law, paths).run(block, duration, plant, stop_angle=HOLD_ANGLE)
    return simulate(params, duration, controller=block, x0=x0, stop_angle=HOLD_ANGLE)


def run_task(task: dict, blobs: dict | None = None) -> dict:
    """One task (in a worker): its row of points, each ``Outcome`` as a dict plus ``alpha0_deg``,
    ``error`` and ``wall_time`` (s).  A point whose run raises is recorded with its error, not held.
    ``task["fmus"]`` (the sweep's FMU entries, ``blobs`` their bytes on a cluster): run on those FMUs;
    absent: the Python reference."""
    from plant_fmu.parameters import PendulumParameters

    from ..sweep.worker import materialize

    params = PendulumParameters.preset(PRESET)
    du = task["du_max"] if task["du_max"] is not None else 1.0  # a block without a move limit ignores it
    paths = None
    if task.get("fmus"):
        paths = materialize({k: v for k, v in task["fmus"].items() if v}, blobs)
    points = []
    for a0 in task["alpha0_deg"]:
        t0 = time.perf_counter()
        x0 = (0.0, math.radians(a0), 0.0, task["alpha_dot0"])
        try:
            run = _run_point(task, params, x0, du, paths)
            rec, error = asdict(classify(run, task["duration"], DT)), None
        except Exception as e:  # noqa: BLE001 - a failing point is recorded, not fatal
            rec = asdict(Outcome(False, None, None, math.nan, -1))
            error = f"{type(e).__name__}: {' '.join(str(e).split())}"
        points.append({"alpha0_deg": a0, **rec, "error": error, "wall_time": time.perf_counter() - t0})
    return {"id": task["id"], "key": task["key"], "points": points, "infra": False}


def infra_record(task: dict, error: str) -> dict:
    return {"id": task["id"], "key": task["key"], "points": [], "infra": True, "error": error}


_POINT_FIELDS = {"alpha0_deg": (int, float), "held": (bool, int), "left_time": (int, float, type(None)),
                 "end_alpha": (int, float, type(None)), "peak_u": (int, float), "first_qp_status": (int, float),
                 "error": (str, type(None))}


def task_record_problem(tasks: dict[str, dict], id_: str, rec: dict) -> str | None:
    """Why ``rec`` (a parsed ``domain_points/<id_>.json``) is not the record of task ``tasks[id_]``,
    or None (:func:`cosim.sweep.storage.load_finished`'s ``check``)."""
    from ..sweep.storage import json_kind

    points = rec.get("points")
    if not isinstance(points, list):
        return f"its 'points' is {json_kind(points)}, not a list"
    if not rec.get("infra") and len(points) != len(tasks[id_]["alpha0_deg"]):
        return f"{len(points)} points, not the task's {len(tasks[id_]['alpha0_deg'])}"
    for k, p in enumerate(points):
        if not isinstance(p, dict):
            return f"its point {k} is {json_kind(p)}, not an object"
        bad = [f for f, types in _POINT_FIELDS.items() if not isinstance(p.get(f), types)]
        if bad:
            return f"the '{bad[0]}' of its point {k} is {json_kind(p.get(bad[0]))}"
    return None


def worker_init() -> None:
    """A terminal's Ctrl-C reaches the whole process group: the workers leave it to the parent,
    which ends them with SIGTERM (default action: nothing to clean up, no FMU is loaded)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
