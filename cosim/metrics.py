"""The metrics of one run, from its recorded columns: the ``metrics`` of ``summary.json``
(:mod:`cosim.results`) and the metric columns of each row of ``sweep.csv`` (:mod:`cosim.sweep`).

All angles in rad, with a ``_deg`` twin; times in s.  Windows (see :func:`run_metrics`):

``after catch``
    balance-mode samples (``mode == 1``) from the catch (the first balance sample) on, up to the
    fall if the pendulum fell.
``settled``
    the samples "after catch" that are at least ``catch_settle`` s after the catch (the
    scenario's ``summary.catch_settle``), and not within ``transient`` s after a set-point change
    (the scenario's reference signal) or within ``summary.disturbance_window`` s after a
    disturbance pulse: the steady state, where oscillation is measured.

Metric columns (:data:`METRICS`):

``completed``        the run reached its end without an FMU error (1/0)
``caught``           the controller was in balance mode at some sample (1/0)
``catch_time``       time of the first balance sample (s; empty if never caught)
``fell``             1 if after the catch |alpha| exceeded the fall angle or the controller left
                     balance mode (back to swing-up, or fault) in the rows recorded; else 0.  A run
                     that failed is not a fall: it has ``completed`` 0 and an ``error``
``fall_time``        when it fell (s; empty if it did not)
``alpha_rms``        RMS of the (wrapped) pendulum angle over the settled windows
``alpha_p2p``        peak-to-peak of alpha over the settled windows
``alpha_max``        max |alpha| over the settled windows
``alpha_max_all``    max |alpha| after catch + catch_settle, transients included (until a fall)
``theta_err_rms``    RMS of theta - theta_ref over the settled windows (after removing nothing:
                     a steady offset counts)
``theta_err_p2p``    peak-to-peak of theta - theta_ref over the settled windows
``theta_err_level_end``  max over the set-point levels that begin at or after catch +
                     catch_settle and end at a set-point change (not the last one, which the run's
                     end or a fall cuts short) of the arm error at the level's end: the mean
                     |theta - theta_ref| over its last 0.1 s (:func:`level_end_errors`);
                     ``theta_err_level_end_mean``: their mean; empty without such a level
``Vm_std``           standard deviation of Vm over the settled windows (V)
``Vm_tv_rate``       total variation of Vm per second: sum |Vm(k) - Vm(k-1)| over the sample pairs
                     inside the settled windows / ``settled_time`` (V/s)
``du_limit_fraction``  fraction of those pairs with |Vm(k) - Vm(k-1)| >= du_max - tol
``u_limit_fraction``   fraction of the settled samples with Vm >= u_max - tol or Vm <= u_min + tol
                     (both empty when the caller gives no limits: ``run_metrics(limits=)``, the
                     controller's ``du_max``, ``u_min``, ``u_max``, :func:`input_limits`; ``tol`` =
                     :data:`LIMIT_TOL`)
``theta_iae``        sum |theta - theta_ref| dt over the "after catch" samples (rad.s; ``_deg_s``)
``energy``           control energy sum Vm^2 dt over the "after catch" samples (V^2.s)
``du2``              sum of the squared input moves (Vm(k) - Vm(k-1))^2 over them (V^2)
``u_max``            max |Vm| over them (V)
``qp_failures``      balance samples whose qp_status > 0, a solver failure (-1 is a sample without
                     a QP: an LQR, a held input), over the whole run, among the rows that
                     show a computed sample (:func:`computed_rows`)
``settled_time``     length of the settled windows (s); 0 means the oscillation columns are empty
``sim_time``         simulated seconds completed

A sweep adds :data:`TIMING`: ``wall_time``, ``rtf``, the point's wall time (s, load + run) and
sim_time / wall_time; these depend on the machine and are not part of the reproducible result.
"""

from __future__ import annotations

import math

import numpy as np

from ihmpc_fmu.outputs import BALANCE

from .scenario import SUMMARY_DEFAULTS

REQUIRED = ("theta", "alpha", "theta_ref", "Vm", "mode")  # the columns the metrics need (and qp_status if recorded)
from .metric_settings import DEFAULT_FALL_DEG, DEFAULT_TRANSIENT  # noqa: E402, F401 - the shared defaults

LIMIT_TOL = 1e-6  # V: a move or a voltage this close to its limit counts as at the limit
LEVEL_END_WINDOW = 0.1  # s at the end of a set-point level over which the arm error is averaged
LIMIT_NAMES = ("du_max", "u_min", "u_max")  # the controller's parameters that bound Vm

ANGLE_METRICS = ("alpha_rms", "alpha_p2p", "alpha_max", "alpha_max_all", "theta_err_rms", "theta_err_p2p",
                 "theta_err_level_end", "theta_err_level_end_mean")
EFFORT_METRICS = ("Vm_std", "Vm_tv_rate", "du_limit_fraction", "u_limit_fraction")
METRICS = (
    "completed", "caught", "catch_time", "fell", "fall_time",
    *[c for a in ANGLE_METRICS for c in (a, a + "_deg")], *EFFORT_METRICS,
    "theta_iae", "theta_iae_deg_s", "energy", "du2", "u_max", "qp_failures", "settled_time", "sim_time",
)
TIMING = ("wall_time", "rtf")  # machine dependent: excluded when comparing runs
INTEGER_METRICS = {"completed", "caught", "fell", "qp_failures"}


def json_float(x) -> float | None:
    """A float for JSON and CSV: None for a missing or non-finite value."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def wrap(a: np.ndarray) -> np.ndarray:
    """Angle(s) wrapped to [-pi, pi): the pendulum's encoder counts whole turns, upright is any 2 pi k."""
    return np.mod(np.asarray(a) + np.pi, 2 * np.pi) - np.pi


def summary_settings(scn) -> dict:
    """The scenario's ``[summary]`` settings over :data:`cosim.scenario.SUMMARY_DEFAULTS` (the one
    place their defaults, ``catch_settle`` among them, are defined)."""
    return {**SUMMARY_DEFAULTS, **(scn.summary if scn is not None else {})}


def computed_rows(n: int, order: str) -> np.ndarray:
    """The rows whose controller outputs come from a sample the controller computed.  In the
    Jacobi order row 0 shows the controller's start values (``qp_status`` -1, no QP solved yet:
    every unit steps after the recording, cosim.master); in the Gauss-Seidel order the
    controller steps before row 0 is recorded."""
    rows = np.ones(n, dtype=bool)
    if order == "jacobi" and n:
        rows[0] = False
    return rows


def event_times(scn, t_end: float) -> tuple[list[float], list[float]]:
    """(set-point change times, disturbance pulse times) of the scenario's signals."""
    if scn is None:
        return [], []
    cfg = summary_settings(scn)
    ref = scn.signals.get(cfg["reference"])
    dist = scn.signals.get(cfg["disturbance"])
    return (list(ref.events(t_end)) if ref is not None else [],
            list(dist.events(t_end)) if dist is not None else [])


def level_end_errors(time, theta, theta_ref, window: float = 0.1, start: float = 0.0) -> np.ndarray:
    """Arm error at the end of each level of the set point: mean |theta - theta_ref| (rad) over
    the last ``window`` s of every interval on which ``theta_ref`` is constant and that begins
    at or after ``start`` s (the run's end closes the last level).  ``time``, ``theta``,
    ``theta_ref``: one value per sample (s, rad).  Returns one value per level, in time order."""
    t, th, ref = (np.asarray(a, dtype=float) for a in (time, theta, theta_ref))
    if not (t.shape == th.shape == ref.shape and t.ndim == 1):
        raise ValueError(f"time, theta, theta_ref must be 1-D of one length, got {t.shape}, {th.shape}, {ref.shape}")
    if not (math.isfinite(window) and window > 0):
        raise ValueError(f"window = {window!r} s must be > 0")
    edges = np.concatenate(([0], np.flatnonzero(np.diff(ref) != 0) + 1, [t.size]))
    errors = []
    for i0, i1 in zip(edges[:-1], edges[1:], strict=True):
        if i1 > i0 and t[i0] >= start:
            last = (t[i0:i1] > t[i1 - 1] - window)
            errors.append(float(np.mean(np.abs(th[i0:i1][last] - ref[i0:i1][last]))))
    return np.array(errors)


def input_limits(scn, start_values: dict[str, dict]) -> dict[str, float] | None:
    """The limits on Vm of the run (:data:`LIMIT_NAMES`, V): those of the instance whose output
    the scenario records as ``Vm``, its start values in the scenario over ``start_values``
    (instance -> {name: default start value}, e.g. from its FMU).  None if Vm is not recorded
    or that instance has no such parameters; ``du_max`` None for a balance law without a move limit
    (the LQR), and the baselines' symmetric voltage limit."""
    source = scn.record.get("Vm") if scn is not None else None
    if source is None or "." not in source:
        return None
    inst = source.split(".", 1)[0]
    given = {k: p.value for k, p in scn.instances[inst].parameters.items()} if inst in scn.instances else {}
    values = {**start_values.get(inst, {}), **given}
    try:
        limits = {k: float(values[k]) for k in LIMIT_NAMES}
    except (KeyError, TypeError, ValueError):
        return None
    from ihmpc_fmu.blocks import BALANCE_LAWS, law_limits  # the controller library, only where a run has limits

    law = str(values.get("balance", "ihmpc")).strip('"')
    if law not in BALANCE_LAWS:
        return limits
    return dict(zip(LIMIT_NAMES, law_limits(law, *(limits[k] for k in LIMIT_NAMES)), strict=True))


def effort_metrics(u: np.ndarray, settled: np.ndarray, step: float, limits: dict | None) -> dict:
    """:data:`EFFORT_METRICS` of the voltage ``u`` over the samples ``settled`` (bool mask, the
    pairs of consecutive settled samples for the moves); ``limits``: :func:`input_limits`."""
    out = dict.fromkeys(EFFORT_METRICS)
    if not np.any(settled):
        return out
    pairs = settled[1:] & settled[:-1]
    du = np.abs(np.diff(u))[pairs]
    out["Vm_std"] = float(np.std(u[settled]))
    out["Vm_tv_rate"] = float(np.sum(du) / (np.sum(settled) * step))
    if limits is not None:
        us = u[settled]
        out["du_limit_fraction"] = (float(np.mean(du >= limits["du_max"] - LIMIT_TOL))
                                    if du.size and limits["du_max"] is not None else None)
        out["u_limit_fraction"] = float(np.mean((us >= limits["u_max"] - LIMIT_TOL)
                                                | (us <= limits["u_min"] + LIMIT_TOL)))
    return out


def run_metrics(cols, step: float, scn, *, order: str = "gauss-seidel", error: str | None = None,
                transient: float = DEFAULT_TRANSIENT, fall_angle: float = math.radians(DEFAULT_FALL_DEG),
                limits: dict | None = None) -> dict:
    """:data:`METRICS` of one run from its recorded columns (``cols[name]``: ``time`` and
    :data:`REQUIRED`, ``qp_status`` if ``"qp_status" in cols``; a dict or a
    :class:`cosim.master.Result`); ``scn`` gives the events and ``[summary]`` settings, ``order``
    the rows that count for ``qp_failures``.  ``error``: the run's error message (the run then
    counts as failed, not fallen).  ``limits``: the controller's ``du_max``, ``u_min``, ``u_max``
    (V, :func:`input_limits`) for the limit fractions (empty without)."""
    t = np.asarray(cols["time"], dtype=float)
    n = t.size
    h = float(step)
    out: dict = {k: None for k in METRICS}
    out["completed"] = int(error is None)
    out["sim_time"] = n * h
    bal = np.asarray(cols["mode"]) == BALANCE
    alpha = wrap(np.asarray(cols["alpha"], dtype=float))
    theta, theta_ref = np.asarray(cols["theta"], dtype=float), np.asarray(cols["theta_ref"], dtype=float)
    err = theta - theta_ref
    u = np.asarray(cols["Vm"], dtype=float)
    qs = np.asarray(cols["qp_status"]) if "qp_status" in cols else np.zeros(n)
    out["qp_failures"] = int(np.sum((qs > 0) & bal & computed_rows(n, order)))
    out["caught"] = int(bool(np.any(bal)))
    fell, fall_time = False, None  # a run that failed is counted as failed (``completed`` 0), not as fallen
    if np.any(bal):
        i0 = int(np.argmax(bal))
        catch = float(t[i0])
        out["catch_time"] = catch
        after = np.arange(n) >= i0
        lost = after & ((~bal) | (np.abs(alpha) > fall_angle))
        if np.any(lost):
            i1 = int(np.argmax(lost))
            fell, fall_time = True, float(t[i1])
            after &= np.arange(n) < i1
        window = after & bal
        cfg = summary_settings(scn)
        ref_ev, dist_ev = event_times(scn, float(t[-1] + h))
        settled = window & (t >= catch + float(cfg["catch_settle"]))
        if np.any(window):
            # the last level is cut by the run's end or the fall: it did not get its full time
            levels = level_end_errors(t[window], theta[window], theta_ref[window], LEVEL_END_WINDOW,
                                      catch + float(cfg["catch_settle"]))[:-1]
            if levels.size:
                out["theta_err_level_end"] = float(np.max(levels))
                out["theta_err_level_end_mean"] = float(np.mean(levels))
        out["alpha_max_all"] = float(np.max(np.abs(alpha[settled]))) if np.any(settled) else None
        for e in ref_ev:
            settled &= ~((t >= e) & (t < e + transient))
        for e in dist_ev:
            settled &= ~((t >= e) & (t < e + float(cfg["disturbance_window"])))
        out["settled_time"] = float(np.sum(settled) * h)
        if np.any(settled):
            a, e = alpha[settled], err[settled]
            out["alpha_rms"] = float(np.sqrt(np.mean(a * a)))
            out["alpha_p2p"] = float(np.ptp(a))
            out["alpha_max"] = float(np.max(np.abs(a)))
            out["theta_err_rms"] = float(np.sqrt(np.mean(e * e)))
            out["theta_err_p2p"] = float(np.ptp(e))
        out.update(effort_metrics(u, settled, h, limits))
        if np.any(window):
            out["theta_iae"] = float(np.sum(np.abs(err[window])) * h)
            out["energy"] = float(np.sum(u[window] ** 2) * h)
            du = np.diff(u)[window[1:] & window[:-1]]
            out["du2"] = float(np.sum(du * du))
            out["u_max"] = float(np.max(np.abs(u[window])))
    else:
        out["settled_time"] = 0.0
    out["fell"] = int(fell)
    out["fall_time"] = fall_time
    for k in ANGLE_METRICS:
        out[k + "_deg"] = math.degrees(out[k]) if out[k] is not None else None
    out["theta_iae_deg_s"] = math.degrees(out["theta_iae"]) if out["theta_iae"] is not None else None
    return {k: (json_float(v) if k not in INTEGER_METRICS and v is not None else v) for k, v in out.items()}
