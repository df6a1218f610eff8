"""The library behind ``cosim``: one keyword-argument function per command (the CLI only parses its
options and calls these).

===============  ==========================================================================
``build``        the FMUs (or a native controller variant) into a folder
``run``          a scenario through the master: result.csv, summary.json, figures
``ssp``          an SSP 1.0 archive of a scenario's system
``scenarios``    the shipped scenarios
``sweep``        :func:`cosim.sweep.run_sweep`: one co-simulation per point, local or on Dask
``bench``        :func:`cosim.bench.run_bench`: the benchmark (``bench.json``)
``bridge``       :func:`cosim.bridge.bridge.run_bridge`: the controller FMU against a rig in real time
``emulate``      :class:`cosim.bridge.emulator.Emulator`: the plant FMU as a rig on a UDP socket
===============  ==========================================================================

Units are SI (s, rad, V).  Bad input raises :class:`~cosim.errors.UserError` (the CLI: one line,
exit 2), a failed build :class:`~cosim.errors.BuildError` (exit 1).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Sequence
from pathlib import Path

from . import fmus
from . import scenario as scenario_mod
from .errors import UserError

__all__ = ["build", "load_scenario", "run", "scenarios", "ssp"]  # and, imported when used, those of _ELSEWHERE

_BUILD_SETS = {None: (fmus.PLANT_FMU, fmus.CONTROLLER_FMU, fmus.CONTROLLER_PY_FMU), "plant": (fmus.PLANT_FMU,),
               "controller": (fmus.CONTROLLER_FMU, fmus.CONTROLLER_PY_FMU), "native": (fmus.CONTROLLER_FMU,),
               "python": (fmus.CONTROLLER_PY_FMU,)}

# the commands whose functions live in their own modules (imported when first used)
_ELSEWHERE = {"sweep": ("cosim.sweep", "run_sweep"), "bench": ("cosim.bench", "run_bench"),
              "bridge": ("cosim.bridge.bridge", "run_bridge"), "emulate": ("cosim.bridge.emulator", "Emulator")}


def __getattr__(name: str):  # sweep, bench, bridge, emulate
    if name in _ELSEWHERE:
        module, attr = _ELSEWHERE[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def build(out: str | Path = "build", *, only: str | None = None, variant: dict | None = None,
          platforms: list[str] | None = None) -> list[Path]:
    """Build the project's FMUs into the folder ``out``; returns the files written.

    ``only``: ``"plant"``, ``"controller"`` (both controllers), ``"native"`` or ``"python"``; default
    all three.  ``variant``: controller parameter values (name -> value, e.g. ``{"m": 12, "R": 0.2}``):
    instead, the native controller FMU of that design as ``out/IHMPCController.fmu`` (structural
    values are built in, settable ones become start values).  ``platforms``: the native FMUs' binaries
    (``"linux64"``, ``"win64"``); default this machine's, and win64 when MinGW-w64 is installed."""
    platforms = fmus.build_platforms(platforms)
    if variant:
        from ihmpc_fmu.native.fmu import build_native_fmu

        try:
            return [build_native_fmu(out, variant, platforms=platforms)]
        except ValueError as e:
            raise UserError(f"controller: {e}") from None
    if only not in _BUILD_SETS:
        raise UserError(f"only={only!r}: choose one of plant, controller, native, python")
    return [fmus.build(name, out, platforms=platforms) for name in _BUILD_SETS[only]]


def load_scenario(scenario: str | Path = "paper", overrides: Sequence[str] = ()) -> scenario_mod.Scenario:
    """A shipped scenario by name (``paper``, ``balance``) or a TOML file, with ``overrides``
    (``"controller.m=12"``, ``"scenario.duration=10"``, ``"signal.theta_ref.amplitude=0.2"``)."""
    if isinstance(scenario, scenario_mod.Scenario):
        if overrides:
            raise UserError("overrides apply to a scenario name or file, not to a loaded Scenario")
        return scenario
    return scenario_mod.load(str(scenario), list(overrides))


def run(scenario: str | Path | scenario_mod.Scenario = "paper", *, out: str | Path | None = None,
        overrides: Sequence[str] = (), order: str | None = None, fmu_dir: str | Path = "build",
        auto_build: bool = True, controller: str = "native", realtime: float | None = None, progress: bool = False,
        figures: bool = True, fmu_log: bool = False, stop=None):
    """Run ``scenario`` (see :func:`load_scenario`); returns ``(result, summary)``
    (:class:`cosim.master.Result`, the summary dict also written as summary.json).

    ``out``: folder for result.csv, summary.json, scenario.toml and the figures (``figures``);
    None writes nothing.  ``order``: ``"gauss-seidel"`` or ``"jacobi"`` (default: the scenario's).
    ``fmu_dir``: folder of the FMUs; missing ones are built there when ``auto_build``.
    ``controller``: ``"native"`` (IHMPCController.fmu) or ``"python"`` (IHMPCControllerPy.fmu).
    ``realtime``: pace the loop on the wall clock at this speed (1 = real time).  ``progress``: a
    progress bar on stderr; ``fmu_log``: the FMUs' messages on stderr; ``stop``: a
    :class:`cosim.stopping.StopRequest` polled once per step.  A failing FMU does not raise:
    ``result.error`` is set and the rows so far are kept (see :func:`cosim.runner.run_scenario`)."""
    from .clock import SPEED_RANGE
    from .runner import run_scenario

    if realtime is not None and not (math.isfinite(realtime) and SPEED_RANGE[0] <= realtime <= SPEED_RANGE[1]):
        raise UserError(f"--realtime {realtime:g}: the speed must be within [{SPEED_RANGE[0]:g}, "
                        f"{SPEED_RANGE[1]:g}] (1 = real time)")
    if isinstance(overrides, str):
        raise UserError(f"overrides must be a list of 'INSTANCE.NAME=VALUE' strings, got the string {overrides!r}")
    scn = load_scenario(scenario, overrides)
    return run_scenario(scn, out, order=order, fmu_dir=fmu_dir, auto_build=auto_build, progress=progress,
                        figures=figures, realtime=realtime, fmu_log=fmu_log, stop=stop, controller=controller)


def ssp(scenario: str | Path = "paper", *, out: str | Path, overrides: Sequence[str] = (),
        fmu_dir: str | Path = "build", auto_build: bool = True, controller: str = "native") -> tuple[Path, list[str]]:
    """Export ``scenario``'s FMUs, connections and parameters as the SSP 1.0 archive ``out``;
    returns (its path, notes on what SSP cannot carry)."""
    from .runner import resolve_fmus
    from .ssp import export_ssp

    scn = load_scenario(scenario, overrides)
    paths = resolve_fmus(scn, fmu_dir, auto_build=auto_build, controller=controller)
    return export_ssp(scn, paths, out)


def scenarios() -> dict[str, scenario_mod.Scenario]:
    """The shipped scenarios, by name."""
    return {name: scenario_mod.load(name) for name in scenario_mod.shipped_scenarios()}
