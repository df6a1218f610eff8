"""``run_scenario``: scenario -> FMUs -> master -> result files (what ``cosim run`` does)."""

from __future__ import annotations

import errno
import json
import math
import sys
from pathlib import Path

from . import fmus
from . import scenario as scenario_mod
from .clock import RealtimeClock
from .errors import UserError, did_you_mean
from .figures import write_figures
from .master import FMUUnit, Result, Unit, build_master
from .progress import ProgressBar
from .results import ResultWriteError, run_limits, summarize, write_csv, write_summary


def resolve_fmus(scn, fmu_dir: str | Path = "build", auto_build: bool = True, skip=(),
                 controller: str = "native") -> dict[str, Path]:
    """instance -> FMU file (missing project FMUs built into ``fmu_dir`` when ``auto_build``).

    ``controller``: ``native`` (the default) or ``python``: which controller FMU an instance of
    ``IHMPCController.fmu`` uses.  On the native one, structural parameters (m, weights, model,
    preset, tuning, terminal) select a variant built for them (and cached by its design's hash)."""
    if controller not in fmus.CONTROLLERS:
        raise UserError(f"--controller {controller!r}: choose {' or '.join(fmus.CONTROLLERS)}")
    out: dict[str, Path] = {}
    for name, inst in scn.instances.items():
        if name in skip:
            continue
        fmu = inst.fmu
        if fmu == "hardware":
            raise UserError(f"scenario {scn.name!r}: its {name} is hardware, not an FMU; run it with "
                            "`cosim bridge --hardware URI` (or `cosim emulate` for a rig emulator)")
        if fmu == fmus.CONTROLLER_FMU and controller == "python":
            fmu = fmus.CONTROLLER_PY_FMU
        if fmu == fmus.CONTROLLER_FMU:
            path = native_controller({k: p.value for k, p in inst.parameters.items()}, fmu_dir,
                                     lambda k, inst=inst: inst.parameters[k].origin)
            if path is not None:
                out[name] = path
                continue
        out[name] = fmus.resolve(fmu, fmu_dir, auto_build)
    return out


def native_controller(values: dict, fmu_dir: str | Path, origin) -> Path | None:
    """The native controller variant for controller parameter ``values`` (name -> value; its
    structural ones select it; built when missing, even with --no-build, which concerns the shipped
    FMUs), or None for the shipped design (or when a value does not convert: the master reports it).
    A bad value is a UserError naming where it came from (``origin(name)``)."""
    from ihmpc_fmu.native.settable import SETTABLE

    if _as_built({k: v for k, v in values.items() if k not in SETTABLE}, fmu_dir):
        return None  # the shipped design, told without importing the controller library (scipy, QP solvers)
    from ihmpc_fmu.fmu.interface import parameter_table

    given = _typed(values, parameter_table())
    structural = {k: v for k, v in (given or {}).items() if k not in SETTABLE}
    if not structural:
        return None
    try:
        return fmus.controller_variant(fmu_dir, structural)
    except ValueError as e:
        raise _controller_error(e, given, origin) from None


CONTROLLER_FMUS = (fmus.CONTROLLER_FMU, fmus.CONTROLLER_PY_FMU)


def _as_built(values: dict, fmu_dir: str | Path) -> bool:
    """Is every one of the structural ``values`` the start value the shipped native controller was built
    with (then it is the design they make)?  Read from its model description; False when in doubt."""
    from .fmu_file import read_fmu_description

    shipped = Path(fmu_dir) / fmus.CONTROLLER_FMU
    if not values or not shipped.is_file():
        return not values
    try:
        built = {v.name: v for v in read_fmu_description(shipped).modelVariables}
    except UserError:
        return False
    for name, value in values.items():
        var = built.get(name)
        if var is None or var.causality != "parameter" or var.start is None or isinstance(value, bool):
            return False
        try:
            if var.type == "String":
                same = isinstance(value, str) and value == var.start
            elif var.type == "Real":
                same = isinstance(value, int | float) and float(value) == float(var.start)
            else:
                same = isinstance(value, int | float) and value == int(var.start)
        except (TypeError, ValueError):
            return False
        if not same:
            return False
    return True


def _typed(values: dict, table) -> dict | None:
    """``values`` of the controller's parameters converted to their FMI types (as the master will),
    unknown names dropped; None if one does not convert (the master reports it, naming the --set)."""
    types = {row[0]: row[1] for row in table}
    out = {}
    for k, v in values.items():
        t = types.get(k)
        try:
            if t == "Integer":
                if isinstance(v, float) and not v.is_integer():
                    return None
                out[k] = int(v)
            elif t == "Real":
                out[k] = float(v)
            elif t == "String":
                out[k] = str(v)
        except (TypeError, ValueError):
            return None
    return out


def _range_ok(v: float, lo: float, hi: float, lo_incl: bool, hi_incl: bool) -> bool:
    return math.isfinite(v) and (v >= lo if lo_incl else v > lo) and (v <= hi if hi_incl else v < hi)


def check_plant_values(given: dict, origin) -> None:
    """Plant parameter ``given`` values (name -> value) by the plant FMU's own rules; ``origin(name)``
    says where a value came from (for the message)."""
    from plant_fmu.build import VARIABLES
    from plant_fmu.parameters import PHYSICAL, check_physical

    table = {v.name: v for v in VARIABLES}
    for k, value in given.items():
        var = table.get(k)
        if var is not None and var.causality == "parameter" and isinstance(value, int | float):
            if not _range_ok(float(value), var.lo, var.hi, var.lo_incl, var.hi_incl):
                raise UserError(f"{origin(k)}: plant.{k} = {value!r} is outside its allowed range {var.range_text()}")
    for k in PHYSICAL:  # the FMU checks the effective value, value x scale, as well
        base, scale = given.get(k, table[k].start), given.get(f"{k}_scale", 1.0)
        try:
            check_physical(k, float(base) * float(scale))
        except ValueError as e:
            who = origin(f"{k}_scale") if f"{k}_scale" in given else origin(k)
            raise UserError(f"{who}: the effective plant.{k} = {base!r} x {scale!r} (the scale): {e}") from None


def check_controller_ranges(given: dict, origin) -> None:
    """Controller parameter ``given`` values (name -> value) against the ranges the controller FMUs
    declare and check at initialization (:mod:`ihmpc_fmu.fmu.variables`: ``u_max`` in [0, 24] V,
    ``max_bad_samples`` >= 1, ...); ``origin(name)`` says where a value came from (for the message)."""
    from ihmpc_fmu.fmu.variables import variables

    for var in variables():
        value = given.get(var.name)
        if value is None or isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if (math.isfinite(var.lo) or math.isfinite(var.hi)) and not _range_ok(
                float(value), var.lo, var.hi, var.lo_incl, var.hi_incl):
            raise UserError(f"{origin(var.name)}: controller.{var.name} = {value!r} is outside its allowed range "
                            f"{var.range_text()}")


def _check_controller(given: dict, origin, step: float, step_origin: str) -> None:
    from ihmpc_fmu.fmu.interface import make_controller, parameter_table

    check_controller_ranges(given, origin)
    values = {name: start for name, _type, start, _unit, _desc in parameter_table()}
    values.update(given)
    try:
        ctrl = make_controller(values, set(given))
    except ValueError as e:
        raise _controller_error(e, given, origin) from None
    Ts = ctrl.tuning.dt
    if not abs(step - Ts) <= 1e-9 * Ts:  # the FMUs' doStep tolerance (ihmpc_fmu/fmu/slave_template.py)
        who = origin("Ts") if "Ts" in given else "the controller's default"
        raise UserError(f"{step_origin}: scenario.step = {step:.12g} s differs from controller.Ts = {Ts:.12g} s "
                        f"({who}): the controller samples every Ts and each communication step must be one sample")


def _controller_error(e: ValueError, given: dict, origin) -> UserError:
    """The library's complaint about controller values, blamed on where the value named came from."""
    named = [k for k in given if f"'{k}'" in str(e) or str(e).startswith(f"unknown {k} ")]
    who = origin(named[0]) if named else "the controller's parameters"
    return UserError(f"{who}: controller: {e}")


def check_physics(scn, values: dict[str, dict]) -> None:
    """The start values of the project's FMUs (``values``: instance -> {name: value}, converted
    to the FMI types; the instances listed are checked) against the rules the FMUs apply at
    initialization (PendulumParameters, Tuning, the plant's variable table): bad physics or
    tuning is bad input found before the run (UserError, exit 2), not an FMU error after loading."""
    for name, given in values.items():
        inst = scn.instances[name]
        kind = Path(inst.fmu).name

        def origin(k, inst=inst):
            p = inst.parameters.get(k)
            return p.origin if p is not None else str(scn.source or "scenario")

        if kind == fmus.PLANT_FMU:
            check_plant_values(given, origin)
        elif kind in CONTROLLER_FMUS:
            _check_controller(given, origin, scn.step, scn.step_origin)


def check_parameters(scn, variables: dict[str, dict], seen: set | None = None) -> dict[str, dict]:
    """Every start value of ``scn`` checked before anything runs, the same for ``cosim run`` and
    each sweep point: known to its FMU (``variables``: instance -> {name: model variable}; the
    instances listed are checked), settable (a parameter or an input start value), converted to
    its FMI type (:func:`cosim.fmu.coerce`), then by the rules the project's FMUs apply at
    initialization (:func:`check_physics`).  ``seen`` (kept across calls by the caller): the
    values of an instance already checked there are not checked again.  Returns instance ->
    {name: value}; bad input is a UserError naming where the value came from."""
    from .fmu import coerce, is_built_value

    values: dict[str, dict] = {}
    for name, md in variables.items():
        inst = scn.instances[name]
        given = values[name] = {}
        for k, p in inst.parameters.items():
            v = md.get(k)
            if v is None:
                raise UserError(f"{p.origin}: {inst.fmu} has no variable {k!r}{did_you_mean(k, md)}")
            # a structural value (a calculatedParameter with its built value) selects the native
            # controller's variant (resolve_fmus): its type is checked here, and the FMU that runs
            # (cosim.fmu.FMUComponent.set_value) checks it is the value it was built with
            if not is_built_value(v) and v.causality not in ("parameter", "input"):
                raise UserError(f"{p.origin}: {name}.{k} is {v.causality}, not a parameter")
            given[k] = coerce(v, p.value, p.origin)
    for name, given in values.items():
        key = repr((name, scn.step, sorted(map(repr, given.items()))))  # the step: checked against the Ts
        if seen is None or key not in seen:
            check_physics(scn, {name: given})
            if seen is not None:
                seen.add(key)
    return values


def run_scenario(scn, out_dir: str | Path | None = None, *, order: str | None = None,
                 fmu_dir: str | Path = "build", auto_build: bool = True, progress=False,
                 figures: bool = True, plant: Unit | None = None, realtime: float | None = None,
                 fmu_log: bool = False, stop=None, controller: str = "native") -> tuple[Result, dict]:
    """Run a :class:`~cosim.scenario.Scenario` (or a scenario name/path) and, if ``out_dir`` is
    given, write ``result.csv``, ``summary.json``, ``scenario.toml`` (as resolved) and the figures.

    A failing FMU does not raise: the result's ``error`` is set and the files hold the rows
    recorded so far.  Bad input raises :class:`UserError`.  ``realtime``: pace the loop on the
    wall clock at this speed (1.0 = real time).  ``plant``: a unit replacing the plant FMU.
    ``stop``: a :class:`cosim.stopping.StopRequest` (a callable, True once a stop is requested, and
    ``.signal``, its name); once set, the run ends after the current step, the results
    so far are written (a write in progress completes) and the summary says ``interrupted``.
    A file that cannot be written (disk full) does not raise: ``summary["write_error"]`` says
    which and how many rows ``result.csv`` kept; ``summary["files"]`` lists the files written whole.
    """
    if isinstance(scn, str):
        scn = scenario_mod.load(scn)
    if order is not None and order not in scenario_mod.ORDERS:
        raise UserError(f"unknown order {order!r}; choose {' or '.join(scenario_mod.ORDERS)}")
    clock = RealtimeClock(realtime) if realtime is not None else None
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"cannot create the output folder {out}: {e.strerror}") from None
    paths = resolve_fmus(scn, fmu_dir, auto_build, skip=("plant",) if plant is not None else (), controller=controller)
    master = build_master(scn, paths, order=order, clock=clock, plant=plant,
                          log_to=sys.stderr if fmu_log else None)
    try:
        check_parameters(scn, {k: u.comp.variables for k, u in master.units.items() if isinstance(u, FMUUnit)})
    except BaseException:
        for u in master.units.values():
            if isinstance(u, FMUUnit):
                u.close()
        raise
    bar = progress if callable(progress) else ProgressBar(scn.name, scn.step) if progress else None  # or bar(k, n)
    res = master.run(scn.duration, progress=bar, stop=stop)  # closes the units on every exit path
    if bar is not None:
        bar.close()
    summary = summarize(res, scn, limits=run_limits(scn, master))
    if stop is not None and stop():
        _mark_interrupted(summary, stop, while_writing=not res.interrupted)
    if out is not None:
        _write_results(res, summary, scn, out, figures, stop)
    return res, summary


def _mark_interrupted(summary: dict, stop, while_writing: bool) -> None:
    summary["interrupted"] = True
    why = getattr(stop, "signal", None) or "a stop request"
    summary["error"] = f"interrupted by {why}" + (" while writing the results" if while_writing else "")


def _write_results(res: Result, summary: dict, scn, out: Path, figures: bool, stop) -> None:
    """result.csv, summary.json (atomic), scenario.toml, the figures.  A signal meanwhile lets the
    writing complete and is then recorded in summary.json; so is a file that could not be written."""
    files: list[str] = []
    summary["files"] = files

    def stopped_now() -> bool:
        if stop is not None and stop() and not summary.get("interrupted"):
            _mark_interrupted(summary, stop, while_writing=True)
            return True
        return False

    csv_error = None
    try:
        write_csv(res, out / "result.csv")
        files.append("result.csv")
    except ResultWriteError as e:  # the rows written before the failure are kept (readable)
        csv_error, summary["write_error"] = e, str(e)
    except OSError as e:
        summary["write_error"] = f"cannot write {out / 'result.csv'}: {e.strerror}"
    stopped_now()

    def summary_file() -> bool:
        if "summary.json" not in files:
            files.append("summary.json")
        try:
            write_summary({k: v for k, v in summary.items() if k != "files"}, out / "summary.json")
            return True
        except OSError as e:
            files.remove("summary.json")  # write_summary is atomic: no summary.json is left
            summary_failed[:] = [f"cannot write {out / 'summary.json'}: {e.strerror}"]
            summary.setdefault("write_error", summary_failed[0])
            return False

    summary_failed: list[str] = []
    if not summary_file():
        if csv_error is None or not csv_error.rows_kept or csv_error.errno not in (errno.ENOSPC, errno.EDQUOT):
            if csv_error is not None:  # both files: the error names both causes
                summary["write_error"] = f"{csv_error}; {summary_failed[0]}"
            return
        # the disk is full of result.csv: its last rows make room for the summary (and its .part)
        need = len(json.dumps(summary, indent=2, default=str)) + 8192
        csv_error = csv_error.drop_rows(need, "summary.json")
        summary["write_error"] = str(csv_error)
        if not summary_file():  # the room was not enough: the rows go back, the error says why
            summary["write_error"] = f"{csv_error.undo_drop()}; {summary_failed[0]}"
    if "write_error" in summary:
        return
    try:
        (out / "scenario.toml").write_text(f"# {scn.name} as run (after --set)\n" + scn.to_toml())
        files.append("scenario.toml")
        if figures:
            files.extend(p.name for p in write_figures(res, out, scn, summary))
    except OSError as e:
        summary["write_error"] = f"cannot write into {out}: {e.strerror}"
    if stopped_now() or "write_error" in summary:
        summary_file()
