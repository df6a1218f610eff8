"""Result files of a run: ``result.csv`` and ``summary.json`` (the figures: :mod:`cosim.figures`).

The summary uses the column names of the shipped scenarios (``theta alpha
theta_ref Vm mode qp_status delta_* tau_d``); columns that a run did not record are skipped.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ihmpc_fmu.outputs import BALANCE
from ihmpc_fmu.outputs import SLACK_NAMES as SLACKS

from .master import Result
from .metrics import REQUIRED, computed_rows, event_times, input_limits, run_metrics, summary_settings, wrap
from .metrics import json_float as _f

__all__ = ["ResultWriteError", "read_csv", "run_limits", "summarize", "wrap", "write_csv", "write_summary"]

INTEGER_COLUMNS = {"mode", "qp_status", "qp_iterations"}
ANGLE_COLUMNS = ("alpha", "alpha_true")  # pendulum angles: wrapped to (-pi, pi] for the summary and figures


# ---------------------------------------------------------------- CSV
CSV_CHUNK_ROWS = 1000  # rows formatted and written at a time; a failed write keeps every whole row written


class ResultWriteError(OSError):
    """A result file could not be written completely (disk full, ...); ``rows_kept`` of ``rows``
    are in the file, which ends on a whole line."""

    def __init__(self, path: Path, rows_kept: int, rows: int, err: OSError, note: str = ""):
        self.path, self.rows_kept, self.rows = path, rows_kept, rows
        self.reason = getattr(err, "reason", None) or err.strerror or str(err)
        super().__init__(err.errno, f"cannot write {path}: {self.reason}; "
                                    f"it holds {rows_kept} of {rows} rows, ending on a whole line{note}")

    def __str__(self) -> str:
        return self.strerror

    def drop_rows(self, nbytes: int, why: str) -> ResultWriteError:
        """Cut whole rows, at least ``nbytes``, off the end of the file (to make room on a full
        disk for ``why``); returns the error with the rows now kept."""
        with open(self.path, "r+b") as f:
            size = f.seek(0, os.SEEK_END)
            start = max(0, size - nbytes - (1 << 20))
            f.seek(start)
            tail = f.read()
            cut = tail.rfind(b"\n", 0, max(0, size - nbytes - start)) + 1
            if start == 0:
                cut = max(cut, tail.find(b"\n") + 1)  # never the header
            dropped = tail.count(b"\n", cut)
            if not dropped:
                return self
            f.truncate(start + cut)
        cut_back = ResultWriteError(self.path, self.rows_kept - dropped, self.rows, self,
                                    f" ({dropped} rows dropped to make room for {why})")
        cut_back._undo = (self, start + cut, tail[cut:])
        return cut_back

    def undo_drop(self) -> ResultWriteError:
        """Put back the rows :meth:`drop_rows` cut (the room they made was not enough): the error
        before the cut, or, if they no longer fit, this one (the file still ends on a whole line)."""
        undo = getattr(self, "_undo", None)
        if undo is None:
            return self
        before, offset, rows = undo
        fd = os.open(self.path, os.O_WRONLY)
        try:
            os.lseek(fd, offset, os.SEEK_SET)
            _write_all(fd, rows)
            return before
        except OSError:
            os.ftruncate(fd, offset)
            return self
        finally:
            os.close(fd)


class _ShortWrite(OSError):
    """A write that failed after ``written`` bytes of its data went to the file."""

    def __init__(self, err: OSError, written: int):
        super().__init__(err.errno, err.strerror)
        self.written = written


def _write_all(fd: int, data: bytes) -> None:
    done = 0
    try:
        while done < len(data):
            done += os.write(fd, memoryview(data)[done:])
    except OSError as e:
        raise _ShortWrite(e, done) from None


def csv_lines(block: np.ndarray, integer: list[bool]) -> str:
    """The rows of ``block`` (k, columns) as CSV lines: each float the shortest text that reads back
    as the same double (``repr``: ``0.004``, not ``0.0040000000000000001``), ``-0`` as ``0``, and
    the ``integer`` columns as integers."""
    b = block + 0.0  # -0.0 + 0.0 is +0.0
    cols = [map(str, b[:, j].astype(np.int64).tolist()) if integer[j] else map(repr, b[:, j].tolist())
            for j in range(b.shape[1])]
    return "".join(",".join(row) + "\n" for row in zip(*cols, strict=True))


def write_csv(res: Result, path: str | Path) -> Path:
    """All recorded rows (up to a failure), header ``time,<columns>``, SI units, full precision
    (:func:`csv_lines`: shortest round-trip numbers, no ``-0``).

    Written to ``<path>.part`` and renamed.  If a write fails (disk full), the file is cut back
    to the last whole row that reached it, still renamed to ``path`` (readable by
    :func:`read_csv`), and :class:`ResultWriteError` says how many rows it holds."""
    path = Path(path)
    n = res.n_rows
    cols = ["time", *res.columns]
    table = np.column_stack([res.time[:n], res.data[:n]]) if n else np.zeros((0, len(cols)))
    # integer columns may hold NaN only if the FMU never wrote them: printed as floats then
    integer = [c in INTEGER_COLUMNS and bool(np.all(np.isfinite(table[:, j]))) for j, c in enumerate(cols)]
    tmp = path.with_name(path.name + ".part")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    good, kept = 0, 0  # bytes and rows of the whole lines in the file
    try:
        try:
            head = (",".join(cols) + "\n").encode()
            _write_all(fd, head)
            good = len(head)
            for a in range(0, n, CSV_CHUNK_ROWS):
                data = csv_lines(table[a:a + CSV_CHUNK_ROWS], integer).encode()
                try:
                    _write_all(fd, data)
                except _ShortWrite as e:  # keep the rows of this chunk that reached the file whole
                    whole = data.rfind(b"\n", 0, e.written) + 1
                    good, kept = good + whole, a + data.count(b"\n", 0, whole)
                    raise
                good += len(data)
                kept = min(n, a + CSV_CHUNK_ROWS)
        except OSError as e:
            os.ftruncate(fd, good)
            raise ResultWriteError(path, kept, n, e) from None
        finally:
            os.close(fd)
    finally:
        os.replace(tmp, path)
    return path


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """``result.csv`` as a dict of columns."""
    with open(path) as f:
        header = f.readline().strip().split(",")
        if not f.readline().strip():
            return {c: np.zeros(0) for c in header}
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, j] for j, c in enumerate(header)}


# ---------------------------------------------------------------- summary
def run_limits(scn, master) -> dict[str, float] | None:
    """The controller's limits on Vm in this run (:func:`cosim.metrics.input_limits`): the
    scenario's start values over the defaults in the model description of each FMU unit."""
    defaults = {name: {k: v.start for k, v in u.comp.variables.items() if v.start is not None}
                for name, u in master.units.items() if hasattr(u, "comp")}
    return input_limits(scn, defaults)


STEADY_KEYS = ("settled_time", "alpha_rms_deg", "alpha_max_deg", "theta_err_rms_deg", "theta_err_level_end_deg",
               "theta_err_level_end_mean_deg", "Vm_std", "Vm_tv_rate", "du_limit_fraction", "u_limit_fraction")


def _extremes(x: np.ndarray, deg: bool = False) -> dict:
    if x.size == 0:
        return {"min": None, "max": None, "abs_max": None}
    out = {"min": _f(np.min(x)), "max": _f(np.max(x)), "abs_max": _f(np.max(np.abs(x)))}
    if deg:
        out.update({k + "_deg": _f(math.degrees(v)) if v is not None else None for k, v in list(out.items())})
    return out


def _pct(x: np.ndarray, q: float) -> float | None:
    return _f(np.percentile(x, q)) if x.size else None


def summarize(res: Result, scn=None, wall_time: float | None = None, limits: dict | None = None) -> dict:
    """summary.json contents; see the README section for the meaning of each entry.  ``limits``:
    the controller's ``du_max``, ``u_min``, ``u_max`` (V, :func:`run_limits`) for the effort metrics."""
    cfg = summary_settings(scn)
    n, h = res.n_rows, res.step
    t = res["time"]
    col = {c: (wrap(res[c]) if c in ANGLE_COLUMNS else res[c]) for c in res.columns}
    out: dict = {
        "scenario": scn.name if scn is not None else None,
        "order": res.order,
        "step": h,
        "duration_requested": scn.duration if scn is not None else None,
        "simulated_time": res.sim_time,
        "rows": n,
        "completed": res.error is None and not res.interrupted,
        "interrupted": res.interrupted,
        "error": str(res.error) if res.error is not None else ("interrupted" if res.interrupted else None),
    }
    metrics = None
    if all(c in res for c in REQUIRED):  # the metrics of a sweep point, by the same function (cosim.metrics)
        metrics = run_metrics(res, h, scn, order=res.order, error=out["error"], limits=limits)
    out["metrics"] = metrics
    if metrics is not None:  # the steady balance at a glance: oscillation, arm error and effort
        out["steady_balance"] = {k: metrics[k] for k in STEADY_KEYS} | {"limits": limits}
    mode = col.get("mode")
    balance = mode == BALANCE if mode is not None else np.ones(n, dtype=bool)
    # catch: first sample in balance mode after a swing-up sample (or the first balance sample)
    catch_time = None
    if mode is not None and np.any(balance):
        catch_time = float(t[np.argmax(balance)])
    out["catch_time"] = catch_time
    out["balance_fraction"] = _f(np.mean(balance)) if n else None
    if mode is not None and catch_time is not None:
        after = t >= catch_time
        out["falls"] = int(np.sum(np.diff(balance[after].astype(int)) < 0))
    after_catch = (t >= catch_time) if catch_time is not None else np.zeros(n, dtype=bool)

    # events: set-point changes and disturbance pulses
    t_end = t[-1] + h if n else 0.0
    ref_sig = scn.signals.get(cfg["reference"]) if scn is not None else None
    ref_events, dist_events = event_times(scn, t_end)
    in_dist = np.zeros(n, dtype=bool)
    for t0 in dist_events:
        in_dist |= (t >= t0) & (t < t0 + cfg["disturbance_window"])
    settled = after_catch & (t >= (catch_time or 0.0) + cfg["catch_settle"]) & balance
    track = settled & ~in_dist
    if ref_sig is not None and ref_sig.active_window(t_end) is not None and ref_sig.type == "square":
        a, b = ref_sig.active_window(t_end)
        out["tracking_window"] = [a, b]

    for name in ("alpha", "alpha_true"):
        if name in col:
            out[f"{name}_after_catch"] = _extremes(col[name][after_catch], deg=True)
            out[f"{name}_tracking"] = _extremes(col[name][track], deg=True)
            out[f"{name}_disturbed"] = _extremes(col[name][in_dist & balance], deg=True)
    if metrics is not None:
        out["theta_iae"], out["theta_iae_deg_s"] = metrics["theta_iae"], metrics["theta_iae_deg_s"]
    if "theta" in col and "theta_ref" in col:
        err = col["theta"] - col["theta_ref"]
        # set points: one entry per level of the reference after the catch
        levels = []
        bounds = sorted({*(e for e in ref_events if catch_time is not None and e > catch_time), t_end})
        starts = [catch_time] + bounds[:-1] if catch_time is not None else []
        for a, b in zip(starts, bounds, strict=False):
            seg = (t >= b - cfg["settle_window"]) & (t < b) & ~in_dist
            if b - a < cfg["settle_window"] or not np.any(seg):
                continue
            e = err[seg]
            levels.append({"start": _f(a), "end": _f(b), "theta_ref": _f(np.mean(col["theta_ref"][seg])),
                           "theta_ref_deg": _f(math.degrees(np.mean(col["theta_ref"][seg]))),
                           "final_error_deg": _f(math.degrees(np.mean(np.abs(e)))),
                           "balanced": bool(np.all(balance[(t >= a) & (t < b)]))})
        out["setpoints"] = levels
    if "Vm" in col:
        u = col["Vm"]
        out["u_all"] = _extremes(u)
        out["u_balance"] = _extremes(u[balance])
        du = np.diff(u)
        bal_pairs = balance[1:] & balance[:-1]
        out["du_balance"] = _extremes(du[bal_pairs])
    if "qp_status" in col and mode is not None:
        qs = col["qp_status"]
        stepped = computed_rows(n, res.order)
        out["qp_failures"] = int(np.sum((qs > 0) & balance & stepped))
        out["qp_solved"] = int(np.sum((qs == 0) & balance & stepped))
        vals, counts = np.unique(qs[balance & stepped], return_counts=True)
        out["qp_status_counts_balance"] = {str(int(v)): int(c) for v, c in zip(vals, counts, strict=True)}
    if "qp_iterations" in col:
        out["qp_iterations_max"] = _f(np.max(col["qp_iterations"][balance])) if np.any(balance) else None
    thr = float(cfg["slack_threshold"])
    slack = {}
    for s in SLACKS:
        if s in col:
            x = col[s][balance]
            slack[s] = {"max_abs": _f(np.max(np.abs(x))) if x.size else None,
                        "active_fraction": _f(np.mean(np.abs(x) > thr)) if x.size else None}
    if slack:
        allx = np.column_stack([col[s] for s in slack])
        act = np.any(np.abs(allx) > thr, axis=1)
        slack["any"] = {"max_abs": _f(np.max(np.abs(allx[balance]))) if np.any(balance) else None,
                        "active_fraction": _f(np.mean(act[balance])) if np.any(balance) else None,
                        "threshold": thr}
        out["slack"] = slack
        # slack activity around each event: peak within event_window, level before the next event
        events = sorted([("setpoint", e) for e in ref_events] + [("disturbance", e) for e in dist_events],
                        key=lambda x: x[1])
        ev_out = []
        mag = np.max(np.abs(allx), axis=1)
        for i, (kind, e) in enumerate(events):
            if catch_time is None or e < catch_time:
                continue
            nxt = events[i + 1][1] if i + 1 < len(events) else t_end
            w = (t >= e) & (t < e + cfg["event_window"]) & balance
            tail = (t >= nxt - cfg["settle_window"]) & (t < nxt) & balance
            before = (t >= e - cfg["settle_window"]) & (t < e) & balance
            ev_out.append({"kind": kind, "time": _f(e),
                           "slack_before": _f(np.max(mag[before])) if np.any(before) else None,
                           "slack_peak": _f(np.max(mag[w])) if np.any(w) else None,
                           "slack_after": _f(np.max(mag[tail])) if np.any(tail) else None})
        out["events"] = ev_out
    # timing
    timing = {}
    for name, st in res.step_times.items():
        if st.size:
            timing[name] = {"doStep_p50_us": _f(np.percentile(st, 50) * 1e6),  # one unit per step: us
                            "doStep_p99_us": _f(np.percentile(st, 99) * 1e6),
                            "doStep_max_us": _f(np.max(st) * 1e6),
                            "doStep_mean_us": _f(np.mean(st) * 1e6)}
    if "solve_time" in col and np.any(balance):
        timing["qp_solve_time_p50_us"] = _pct(col["solve_time"][balance] * 1e6, 50)
        timing["qp_solve_time_p99_us"] = _pct(col["solve_time"][balance] * 1e6, 99)
    wall = res.wall_time if wall_time is None else wall_time
    timing["setup_time_s"] = _f(res.setup_time)
    timing["loop_time_s"] = _f(res.loop_time)
    timing["wall_time_s"] = _f(wall)
    timing["real_time_factor"] = _f(res.sim_time / res.loop_time) if res.loop_time > 0 else None
    timing["real_time_factor_total"] = _f(res.sim_time / wall) if wall > 0 else None
    if res.clock is not None:
        timing["overruns"] = res.clock.overruns
        timing["max_late_us"] = _f(res.clock.max_late * 1e6)
    out["timing"] = timing
    return out


def write_summary(summary: dict, path: str | Path) -> Path:
    """Atomic: a complete file or none (on failure an older summary.json there is removed too,
    so it can never be taken for this run's)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
        os.replace(tmp, path)
    except OSError:
        for p in (tmp, path):
            p.unlink(missing_ok=True)
        raise
    return path
