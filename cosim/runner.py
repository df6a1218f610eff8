"""``run_scenario``: scenario -> FMUs -> master -> result files (what ``cosim run`` does)."""

from __future__ import annotations

import sys
from pathlib import Path

from . import fmus
from . import scenario as scenario_mod
from .errors import UserError
from .master import Result, Unit, WallClock, build_master
from .progress import ProgressBar
from .results import summarize, write_csv, write_figures, write_summary


def resolve_fmus(scn, fmu_dir: str | Path = "build", auto_build: bool = True, skip=()) -> dict[str, Path]:
    """instance -> FMU file (missing project FMUs built into ``fmu_dir`` when ``auto_build``)."""
    return {name: fmus.resolve(inst.fmu, fmu_dir, auto_build) for name, inst in scn.instances.items()
            if name not in skip}


def run_scenario(scn, out_dir: str | Path | None = None, *, order: str | None = None,
                 fmu_dir: str | Path = "build", auto_build: bool = True, progress: bool = False,
                 figures: bool = True, plant: Unit | None = None, realtime: float | None = None,
                 fmu_log: bool = False) -> tuple[Result, dict]:
    """Run a :class:`~cosim.scenario.Scenario` (or a scenario name/path) and, if ``out_dir`` is
    given, write ``result.csv``, ``summary.json``, ``scenario.toml`` (as resolved) and the figures.

    A failing FMU does not raise: the result's ``error`` is set and the files hold the rows
    recorded so far.  Bad input raises :class:`UserError`.  ``realtime``: pace the loop on the
    wall clock at this speed (1.0 = real time).  ``plant``: a unit replacing the plant FMU.
    """
    if isinstance(scn, str):
        scn = scenario_mod.load(scn)
    if order is not None and order not in scenario_mod.ORDERS:
        raise UserError(f"unknown order {order!r}; choose {' or '.join(scenario_mod.ORDERS)}")
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"cannot create the output folder {out}: {e.strerror}") from None
    paths = resolve_fmus(scn, fmu_dir, auto_build, skip=("plant",) if plant is not None else ())
    clock = WallClock(realtime) if realtime else None
    master = build_master(scn, paths, order=order, clock=clock, plant=plant,
                          log_to=sys.stderr if fmu_log else None)
    bar = ProgressBar(scn.name, scn.step) if progress else None
    res = master.run(scn.duration, progress=bar)
    if bar is not None:
        bar.close()
    summary = summarize(res, scn)
    if out is not None:
        write_csv(res, out / "result.csv")
        write_summary(summary, out / "summary.json")
        (out / "scenario.toml").write_text(f"# {scn.name} as run (after --set)\n" + scn.to_toml())
        if figures:
            write_figures(res, out, scn, summary)
    return res, summary
