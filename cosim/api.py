"""The library behind ``cosim``: one keyword-argument function per command, with the command's
option names (``--fmu-dir`` is ``fmu_dir``, ``--out`` is ``out``; ``--set`` is ``overrides``,
``--no-build`` is ``auto_build=False``, ``--quiet`` is ``progress=False``).  The CLI only parses its
options and calls these; ``import cosim`` gives each of them as ``cosim.NAME``.

===============  ==========================================================================
``build``        the FMUs (or a native controller variant) into a folder
``run``          a scenario through the master: result.csv, summary.json, figures
``ssp``          an SSP 1.0 archive of a scenario's system
``sweep``        one co-simulation per point of a grid x Monte Carlo, local or on Dask
``study``        a study on top of the sweep machinery (``"domain"``: domain of attraction)
``bench``        the benchmark against libcosim, fmpy.ssp and ecos (``bench.json``)
``bridge``       the controller FMU against a rig (or ``cosim emulate``) in real time
``emulate``      :class:`cosim.bridge.emulator.Emulator`: the plant FMU as a rig on a UDP socket
``scenarios``    the shipped scenarios
===============  ==========================================================================

Units are SI (s, rad, V) except where a parameter names its unit as the CLI option does (the
bridge's limits in degrees, its spin in microseconds).  Errors:

- bad input raises :class:`~cosim.errors.UserError` (the CLI: one line, exit code 2);
- a failed build raises :class:`~cosim.errors.BuildError` (exit code 1);
- a run whose FMU fails, or whose results cannot be written, raises :class:`RunError` (exit code 1),
  which carries the result and summary of the run up to the failure.

``progress``: ``True`` (the default of the long commands) draws on stderr what the CLI draws;
``False`` nothing; a callable receives :class:`cosim.progress.Progress` events instead (builds,
variants, the run's simulated time, a sweep's or a study's points).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import fmus
from . import scenario as scenario_mod
from .errors import SimulationError, UserError
from .progress import Progress, current, reporting, stderr_lines

if TYPE_CHECKING:  # the return types, imported when used
    from .bridge.bridge import BridgeOutcome
    from .bridge.emulator import Emulator
    from .result import Result
    from .studies.domain_run import DomainResult
    from .sweep.run import SweepResult

__all__ = ["RunError", "bench", "bridge", "build", "emulate", "load_scenario", "run", "scenarios", "ssp", "study",
           "sweep"]

ProgressArg = bool | Callable[[Progress], None] | None

_BUILD_SETS = {None: (fmus.PLANT_FMU, fmus.CONTROLLER_FMU, fmus.CONTROLLER_PY_FMU), "plant": (fmus.PLANT_FMU,),
               "controller": (fmus.CONTROLLER_FMU, fmus.CONTROLLER_PY_FMU), "native": (fmus.CONTROLLER_FMU,),
               "python": (fmus.CONTROLLER_PY_FMU,)}


class RunError(SimulationError):
    """A run that failed: an FMU failed (``cause`` is its :class:`~cosim.errors.SimulationError`,
    naming the instance, the call and the simulated time), or its result files could not be
    written (``cause`` is None; ``summary["write_error"]`` says which and how many rows were kept).

    Attributes
    ----------
    result : cosim.result.Result
        The rows recorded up to the failure.
    summary : dict
        The run's summary (as in ``summary.json``, when written).
    cause : cosim.errors.SimulationError or None
        The FMU's failure.
    """

    def __init__(self, result: Result, summary: dict, cause: SimulationError | None, message: str):
        self.result, self.summary, self.cause = result, summary, cause
        c = cause
        super().__init__(c.instance if c else "results", c.call if c else "write", c.time if c else result.sim_time,
                         c.detail if c else message, c.variable if c else None)
        self.args = (message,)

    def __str__(self) -> str:
        return self.args[0]


def _callback(progress: ProgressArg, prefix: str) -> Callable[[Progress], None] | None:
    if progress is None or progress is False:
        return None
    return stderr_lines(prefix) if progress is True else progress


def build(out: str | Path = "build", *, only: str | None = None, variant: dict | None = None,
          platform: str | Sequence[str] | None = None, progress: ProgressArg = True) -> list[Path]:
    """Build the project's FMUs (``cosim build``).

    Parameters
    ----------
    out : str or Path
        Output folder (created).
    only : {None, "plant", "controller", "native", "python"}
        Build only the plant, both controllers, or one controller; default all three
        (RotaryPendulum.fmu, IHMPCController.fmu, IHMPCControllerPy.fmu).
    variant : dict, optional
        Controller parameter values (name -> value, e.g. ``{"m": 12, "R": 0.2}``): instead, the
        native controller FMU of that design as ``out/IHMPCController.fmu`` (structural values are
        built in, settable ones become start values).
    platform : str or list of str, optional
        The native FMUs' binaries, ``"linux64"`` and/or ``"win64"``; default this machine's, and
        win64 when MinGW-w64 is installed.
    progress : bool or callable
        A line on stderr per FMU (True), nothing (False), or :class:`~cosim.progress.Progress`
        events (unit ``"FMUs"``) to a callable.

    Returns
    -------
    list of Path
        The FMU files written.
    """
    platforms = fmus.build_platforms([platform] if isinstance(platform, str) else list(platform or []) or None)
    cb = _callback(progress, "cosim build")
    on = ", ".join(platforms)
    with reporting(cb):
        if variant:
            from ihmpc_fmu.native.fmu import build_native_fmu

            if cb:
                cb(Progress(f"building {fmus.CONTROLLER_FMU} (variant)", 0, 1, "FMUs", on))
            try:
                return [build_native_fmu(out, variant, platforms=platforms)]
            except ValueError as e:
                raise UserError(f"controller: {e}") from None
        if only not in _BUILD_SETS:
            raise UserError(f"only={only!r}: choose one of plant, controller, native, python")
        names, paths = _BUILD_SETS[only], []
        for i, name in enumerate(names):
            if cb:
                cb(Progress(f"building {name}", i, len(names), "FMUs",
                            on if name in fmus.NATIVE_FMUS else "pythonfmu"))
            paths.append(fmus.build(name, out, platforms=platforms))
        return paths


def load_scenario(scenario: str | Path = "paper", overrides: Sequence[str] = ()) -> scenario_mod.Scenario:
    """A shipped scenario by name (``paper``, ``balance``, ``tracking``) or a TOML file.

    Parameters
    ----------
    scenario : str or Path or Scenario
        The name, the file, or a loaded :class:`~cosim.scenario.Scenario` (then no overrides).
    overrides : list of str
        ``--set`` items: ``"controller.m=12"``, ``"scenario.duration=10"``,
        ``"signal.theta_ref.amplitude=0.2"``.

    Returns
    -------
    cosim.scenario.Scenario
    """
    if isinstance(overrides, str):
        raise UserError(f"overrides must be a list of 'INSTANCE.NAME=VALUE' strings, got the string {overrides!r}")
    if isinstance(scenario, scenario_mod.Scenario):
        if overrides:
            raise UserError("overrides apply to a scenario name or file, not to a loaded Scenario")
        return scenario
    return scenario_mod.load(str(scenario), list(overrides))


def run(scenario: str | Path | scenario_mod.Scenario = "paper", *, out: str | Path | None = None,
        overrides: Sequence[str] = (), order: str | None = None, fmu_dir: str | Path = "build",
        auto_build: bool = True, controller: str = "native", realtime: float | None = None,
        progress: ProgressArg = False, figures: bool = True, fmu_log: bool = False, stop=None) -> tuple[Result, dict]:
    """Run a scenario through the co-simulation master (``cosim run``).

    Parameters
    ----------
    scenario : str or Path or Scenario
        See :func:`load_scenario`.
    out : str or Path, optional
        Folder for result.csv, summary.json, scenario.toml and the figures; None (the default
        here; the CLI's is ``results/<scenario>/``) writes nothing.
    overrides : list of str
        ``--set`` items (see :func:`load_scenario`).
    order : {None, "gauss-seidel", "jacobi"}
        Stepping order; default the scenario's.
    fmu_dir : str or Path
        Folder of the FMUs; missing ones are built there when ``auto_build``.
    controller : {"native", "python"}
        IHMPCController.fmu (C with DAQP) or IHMPCControllerPy.fmu (pythonfmu).
    realtime : float, optional
        Pace the loop on the wall clock at this speed (1 = real time).
    progress : bool or callable
        The progress bar on stderr (True), or :class:`~cosim.progress.Progress` events
        (simulated seconds, unit ``"s"``; builds of missing FMUs, unit ``"FMUs"``) to a callable.
    figures : bool
        Write the PNG figures into ``out``.
    fmu_log : bool
        The FMUs' log messages on stderr.
    stop : cosim.stopping.StopRequest, optional
        Polled once per step; once set, the run ends and ``summary["interrupted"]`` is True (not
        an error: the call returns).

    Returns
    -------
    result : cosim.result.Result
        ``result.time`` (n,) s, ``result.data`` (n, len(result.columns)) in SI units, one row per
        2 ms communication step; ``result["alpha"]`` one column.
    summary : dict
        What summary.json holds (metrics, limits, timing in microseconds per step).

    Raises
    ------
    RunError
        An FMU failed (``e.cause``) or the files could not be written; ``e.result`` and
        ``e.summary`` hold the run up to there (and ``out`` the rows so far).
    UserError
        Bad input (a name, a value, a path).
    """
    from .clock import SPEED_RANGE
    from .progress import SimTimeProgress
    from .runner import run_scenario

    if realtime is not None and not (math.isfinite(realtime) and SPEED_RANGE[0] <= realtime <= SPEED_RANGE[1]):
        raise UserError(f"--realtime {realtime:g}: the speed must be within [{SPEED_RANGE[0]:g}, "
                        f"{SPEED_RANGE[1]:g}] (1 = real time)")
    scn = load_scenario(scenario, overrides)
    cb = _callback(progress, "cosim run") if progress is not True else None
    bar = SimTimeProgress(cb, f"run {scn.name}", scn.step) if cb else bool(progress)
    with reporting(cb or current() or stderr_lines("cosim")):
        res, summary = run_scenario(scn, out, order=order, fmu_dir=fmu_dir, auto_build=auto_build, progress=bar,
                                    figures=figures, realtime=realtime, fmu_log=fmu_log, stop=stop,
                                    controller=controller)
    if summary.get("write_error") or res.error is not None:
        msgs = [str(res.error)] if res.error is not None else []
        if summary.get("write_error"):
            msgs.append(summary["write_error"])
        raise RunError(res, summary, res.error, "; ".join(msgs))
    return res, summary


def ssp(scenario: str | Path = "paper", *, out: str | Path, overrides: Sequence[str] = (),
        fmu_dir: str | Path = "build", auto_build: bool = True, controller: str = "native") -> tuple[Path, list[str]]:
    """Export a scenario's FMUs, connections and parameters as an SSP 1.0 archive (``cosim ssp``).

    Parameters
    ----------
    scenario, overrides, fmu_dir, auto_build, controller
        As in :func:`run`.
    out : str or Path
        The ``.ssp`` file to write.

    Returns
    -------
    path : Path
        The archive.
    notes : list of str
        What SSP cannot carry of the scenario (time signals, the stepping order).
    """
    from .runner import resolve_fmus
    from .ssp import export_ssp

    scn = load_scenario(scenario, overrides)
    with reporting(current() or stderr_lines("cosim")):
        paths = resolve_fmus(scn, fmu_dir, auto_build=auto_build, controller=controller)
    return export_ssp(scn, paths, out)


def scenarios() -> dict[str, scenario_mod.Scenario]:
    """The shipped scenarios.

    Returns
    -------
    dict of str to cosim.scenario.Scenario
        By name (``paper``, ``balance``, ``tracking``, ...).
    """
    return {name: scenario_mod.load(name) for name in scenario_mod.shipped_scenarios()}


def _items(option: str, items, parse) -> list:
    if isinstance(items, str):
        raise UserError(f"{option}: give a list of items, got the string {items!r}")
    return [parse(x) if isinstance(x, str) else tuple(x) for x in items]


def sweep(scenario: str | Path, *, grid: Sequence = (), random: Sequence = (), samples: int | None = None,
          seed: int = 0, duration: float | None = None, out: str | Path | None = None, workers: int | None = None,
          scheduler: str | None = None, overrides: Sequence[str] = (), fmu_dir: str | Path = "build",
          auto_build: bool = True, controller: str = "native", transient: float | None = None,
          fall_angle: float | None = None, retry_failed: bool = False, figures: bool = True,
          progress: ProgressArg = True) -> SweepResult:
    """Run a scenario once per point of a grid x Monte Carlo (``cosim sweep``).

    Parameters
    ----------
    scenario : str or Path
        A shipped scenario or a TOML file.
    grid : list
        ``"NAME=V1,V2,..."`` (or ``NAME=A:B:STEP``) strings as ``--grid`` takes them, or
        ``(name, values)`` pairs; the points are their cartesian product.
    random : list
        ``"NAME=DIST"`` strings as ``--random`` takes them (``plant.Beq_scale=uniform(0.5,2)``), or
        ``(name, cosim.sweep.Dist)`` pairs.
    samples : int, optional
        Random draws per grid point (default 1).
    seed : int
        Seed of the draws.
    duration : float, optional
        Simulated seconds of each point (default the scenario's).
    out : str or Path, optional
        Output folder (default ``results/sweep-<scenario>/``, as the CLI's); rerun to resume.
    workers : int, optional
        Local worker processes (default the CPUs available).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask distributed scheduler instead.
    overrides, fmu_dir, auto_build, controller
        As in :func:`run`, for every point.
    transient : float, optional
        Seconds after each set-point change left out of the steady-state metrics.
    fall_angle : float, optional
        |alpha| after the catch that counts as fallen, in degrees.
    retry_failed : bool
        Rerun the points recorded with an error.
    figures : bool
        figure7.png and robustness.png.
    progress : bool or callable
        The bar on stderr, or :class:`~cosim.progress.Progress` events (unit ``"points"``; the
        variants built before the first point, unit ``"FMUs"``) to a callable.

    Returns
    -------
    cosim.sweep.SweepResult
        ``points``, ``records`` (point id -> metrics), the counts ``ran``, ``skipped``, ``failed``,
        ``infra``, ``fell``, ``csv_path`` (sweep.csv) and ``figures``.  A point that fails is recorded
        with its error (the sweep goes on); this does not raise.
    """
    from .metrics import DEFAULT_FALL_DEG, DEFAULT_TRANSIENT
    from .sweep import parse_grid, parse_random, run_sweep

    grid = _items("grid", grid, parse_grid)
    random = _items("random", random, parse_random)
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    out = Path(out) if out is not None else Path("results") / f"sweep-{Path(scenario).stem}"
    with reporting(_callback(progress, "cosim sweep")):  # True: lines for the builds, the bar for the points
        return run_sweep(str(scenario), grid=grid, random=random, samples=samples, seed=seed, duration=duration,
                         out=out, workers=workers, scheduler=scheduler, overrides=list(overrides), fmu_dir=fmu_dir,
                         auto_build=auto_build, progress=bool(progress), figures=figures,
                         transient=DEFAULT_TRANSIENT if transient is None else transient,
                         fall_angle_deg=DEFAULT_FALL_DEG if fall_angle is None else fall_angle,
                         retry_failed=retry_failed, controller=controller)


def study(name: str = "domain", *, size: int = 41, limits_size: int | None = None,
          du_max: Sequence[float] = (0.5, 1.0, 2.0), u_max: Sequence[float] = (12.0, 5.0),
          controllers: Sequence[str] | None = None, duration: float = 5.0, out: str | Path | None = None,
          workers: int | None = None, scheduler: str | None = None, figures: bool = True,
          progress: ProgressArg = True) -> DomainResult:
    """Run a study (``cosim study NAME``); the one shipped is ``"domain"``, the domain of attraction.

    Parameters
    ----------
    name : {"domain"}
        The study.
    size : int
        Points per axis at the main limits: alpha0 in [-30, 30] deg x alpha_dot0 in [-6, 6] rad/s.
    limits_size : int, optional
        Points per axis at the other pairs of limits (default ``size``).
    du_max : sequence of float
        Move limits |du| <= V, in V.
    u_max : sequence of float
        Input limits |u| <= V, in V.
    controllers : sequence of str, optional
        Of :data:`cosim.studies.BLOCKS` (default all).
    duration : float
        Simulated seconds of each point.
    out : str or Path, optional
        Output folder (default ``results/domain/``); rerun to resume.
    workers, scheduler
        As in :func:`sweep`.
    figures : bool
        domain.png and domain_limits.png.
    progress : bool or callable
        The bar on stderr, or :class:`~cosim.progress.Progress` events to a callable.

    Returns
    -------
    cosim.studies.DomainResult
        ``areas`` (one dict per controller and limits: ``area`` in deg x rad/s, ``held``, ``points``),
        ``files`` written, ``ran``, ``skipped``, ``infra``, ``wall_time`` (s).
    """
    from .studies import BLOCKS, DomainSettings, run_domain

    if name != "domain":
        raise UserError(f"study {name!r}: the studies are: domain")
    if scheduler and not scheduler.partition("://")[1]:
        raise UserError(f"--scheduler {scheduler}: expected an address like tcp://HOST:PORT")
    settings = DomainSettings(size=size, du_max=tuple(float(v) for v in du_max), u_max=tuple(float(v) for v in u_max),
                              controllers=tuple(BLOCKS if controllers is None else controllers), duration=duration,
                              limits_size=limits_size)
    with reporting(_callback(progress, "cosim study")):
        return run_domain(settings, out=Path(out) if out is not None else Path("results/domain"), workers=workers,
                          scheduler=scheduler, progress=bool(progress), figures=figures)


def bench(scenario: str = "paper", *, out: str | Path = "results/bench", duration: float | None = None,
          overrides: Sequence[str] = (), fmu_dir: str | Path = "build", auto_build: bool = True,
          controller: str = "native", cpu: int | None = None, repeat: int = 3,
          progress: ProgressArg = True) -> dict[str, Any]:
    """Time our master against libcosim, fmpy.ssp and ecos on the same FMUs (``cosim bench``).

    Parameters
    ----------
    scenario : str
        The scenario to time.
    out : str or Path
        Folder of bench.json.
    duration : float, optional
        Simulated seconds (default the scenario's).
    overrides, fmu_dir, auto_build
        As in :func:`run`.
    controller : {"native", "python"}
        ``"native"`` times both controller FMUs, ``"python"`` the Python one only.
    cpu : int, optional
        CPU to pin every timed process to (default the last one available).
    repeat : int
        Runs of each engine; the fastest is reported.
    progress : bool or callable
        A line on stderr per engine run, or :class:`~cosim.progress.Progress` events (the line as
        ``detail``) to a callable.

    Returns
    -------
    dict
        What bench.json holds: ``rtf``, ``ratio_vs_*``, ``controller_step_p50_us``, ``engines``, ...
        (see :mod:`cosim.bench`).  An engine that fails is recorded with its error.
    """
    import sys

    from .bench import run_bench

    cb = _callback(progress, "cosim bench") if progress is not True else None
    if progress is True:
        def log(m):
            print(m, file=sys.stderr)
    elif cb is not None:
        def log(m):
            cb(Progress("bench", 0, None, "", m))
    else:
        def log(m):
            pass
    if controller not in fmus.CONTROLLERS:
        raise UserError(f"--controller {controller!r}: choose {' or '.join(fmus.CONTROLLERS)}")
    with reporting(cb or current() or stderr_lines("cosim")):
        return run_bench(out_dir=Path(out), scenario=str(scenario), duration=duration, overrides=list(overrides),
                         fmu_dir=fmu_dir, auto_build=auto_build, cpu=cpu, repeat=repeat, log=log,
                         controllers=("native", "python") if controller == "native" else ("python",))


def bridge(hardware: str, *, fmu: str | Path | None = None, duration: float = 60.0, out: str | Path = "results/bridge",
           overrides: Sequence[str] = (), rig: str | None = None, theta_ref: float = 0.0, v_max: float | None = None,
           theta_limit: float = 90.0, alpha_limit: float = 40.0, timeout: float = 0.02, watchdog: float = 0.05,
           spin: float = 600.0, priority: int | None = None, cpu: str | Sequence[int] | None = None,
           fmu_dir: str | Path = "build", auto_build: bool = True, controller: str = "native",
           stop=None) -> BridgeOutcome:
    """Drive a rig (or ``cosim emulate``) from the controller FMU in real time (``cosim bridge``).

    Parameters
    ----------
    hardware : str
        ``udp://HOST:PORT`` (a custom rig or the emulator) or ``quanser:BOARD:ID``.
    fmu : str or Path, optional
        The controller FMU (default ``fmu_dir/IHMPCController.fmu``, or the native variant that
        ``rig`` and structural ``overrides`` select, built if missing).
    duration : float
        Seconds to run.
    out : str or Path
        Folder of bridge.csv (one row per 2 ms sample, written as the run goes) and
        bridge_summary.json.
    overrides : list of str
        ``controller.NAME=VALUE`` items.
    rig : {None, "srv02-rotpen", "qube-servo2"}
        Rig data (default from the hardware).
    theta_ref : float
        Arm set point, rad.
    v_max : float, optional
        Voltage clip, V (default the rig's).
    theta_limit, alpha_limit : float
        Trip limits, deg (0 = off).
    timeout, watchdog : float
        Hardware read timeout and rig-side watchdog, s.
    spin : float
        Busy-wait before each deadline, microseconds (as ``--spin``).
    priority : int, optional
        Try SCHED_FIFO at this priority (1-99).
    cpu : str or list of int, optional
        Pin the loop to these CPUs (``"1"``, ``"0,1"`` or ``[0, 1]``).
    fmu_dir, auto_build, controller
        As in :func:`run`, for the default controller FMU.
    stop : cosim.stopping.StopRequest, optional
        Else the bridge installs its own SIGINT/SIGTERM handlers for the run.

    Returns
    -------
    cosim.bridge.bridge.BridgeOutcome
        ``code`` (the CLI's exit code: 0 done, 1 controller failure, 3 safety trip, 4 hardware
        fault, 130 stopped), ``reason`` (one line), ``stats`` (deadline statistics, microseconds),
        ``rows``, ``log_path``, ``notes``.  A typed result rather than an exception: a trip or a
        fault is how a rig run ends, with the rig's stop report and the log up to it.
    """
    from .bridge.backends import rig_preset_for
    from .bridge.bridge import check_options, default_controller, parse_cpus, run_bridge

    cpus = parse_cpus(cpu) if isinstance(cpu, str) else (list(cpu) if cpu is not None else None)
    check_options(duration=duration, step=0.002, timeout=timeout, watchdog=watchdog, spin=spin * 1e-6,
                  theta_limit_deg=theta_limit, alpha_limit_deg=alpha_limit, theta_ref=theta_ref, priority=priority)
    if fmu is None:
        with reporting(current() or stderr_lines("cosim")):
            fmu = default_controller(controller, list(overrides), fmu_dir, auto_build=auto_build,
                                     preset=rig or rig_preset_for(hardware))
    return run_bridge(hardware, fmu, duration=duration, out_dir=out, overrides=list(overrides), rig=rig, v_max=v_max,
                      theta_limit_deg=theta_limit, alpha_limit_deg=alpha_limit, timeout=timeout, watchdog=watchdog,
                      spin=spin * 1e-6, priority=priority, cpus=cpus, theta_ref=theta_ref, stop=stop)


def emulate(fmu: str | Path, **kwargs) -> Emulator:
    """The plant FMU ``fmu`` as a rig on UDP (``cosim emulate``); keyword arguments as
    :class:`cosim.bridge.emulator.Emulator`'s.  Serve it with ``.serve(duration)``, then ``.close()``.

    Returns
    -------
    cosim.bridge.emulator.Emulator
    """
    from .bridge.emulator import Emulator

    return Emulator(fmu, **kwargs)
