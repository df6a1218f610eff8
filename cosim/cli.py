"""``cosim``: the command line.  Each subcommand maps onto one function of the package.

Errors a user can cause (a bad path, a bad value) end in one line on stderr and exit code 2.
A run whose FMU fails ends with a one-line message naming the FMU, the call and the time, the
results recorded so far written, and exit code 1.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .errors import SimulationError, UserError
from .options import OneLineParser, add_fmu_options
from .stopping import STOP_SIGNALS, StopRequest

__all__ = ["STOP_SIGNALS", "StopRequest", "UserError", "add_fmu_options", "main", "parser"]


def _one_line(e: BaseException) -> str:
    return " ".join(line.strip() for line in str(e).splitlines() if line.strip())


def _build(args) -> int:
    from . import fmus

    out = Path(args.out)
    built = []
    platforms = fmus.build_platforms(args.platform)
    if args.set:
        return _build_variant(args, out, platforms)
    wanted = {None: (fmus.PLANT_FMU, fmus.CONTROLLER_FMU, fmus.CONTROLLER_PY_FMU), "plant": (fmus.PLANT_FMU,),
              "controller": (fmus.CONTROLLER_FMU, fmus.CONTROLLER_PY_FMU), "native": (fmus.CONTROLLER_FMU,),
              "python": (fmus.CONTROLLER_PY_FMU,)}[args.only]
    for name in wanted:
        if not fmus.builder_available(name):
            print(f"cosim build: note: the builder of {name} ({fmus.BUILDERS[name][2]}) is not available yet; "
                  "skipped", file=sys.stderr)
            continue
        path = fmus.build(name, out, platforms=platforms)
        built.append(path)
        print(f"wrote {path}")
    if not built:
        raise UserError("nothing was built")
    return 0


def _build_variant(args, out: Path, platforms: list[str]) -> int:
    """``cosim build --set controller.m=12 ...``: the native controller FMU of that design, as
    ``OUT/IHMPCController.fmu``, for an FMI tool."""
    from ihmpc_fmu.native.fmu import build_native_fmu

    from .scenario import parse_value

    values = {}
    for item in args.set:
        name, sep, text = item.partition("=")
        inst, dot, var = name.strip().partition(".")
        if not sep or not dot or inst != "controller" or not var:
            raise UserError(f"--set {item}: expected controller.NAME=VALUE (a native controller variant)")
        values[var] = parse_value(text)
    try:
        path = build_native_fmu(out, values, platforms=platforms)
    except ValueError as e:
        raise UserError(f"--set: controller: {e}") from None
    print(f"wrote {path}")
    return 0


def _run(args) -> int:
    from . import scenario as scenario_mod
    from .runner import run_scenario

    if args.realtime is not None and not (math.isfinite(args.realtime) and args.realtime > 0):
        raise UserError(f"--realtime {args.realtime:g}: the speed must be > 0 (1 = real time)")
    scn = scenario_mod.load(args.scenario, args.set)
    out = Path(args.out) if args.out else Path("results") / scn.name
    res, summary = run_scenario(scn, out, order=args.order, fmu_dir=args.fmu_dir, auto_build=not args.no_build,
                                progress=not args.quiet, figures=not args.no_figures, realtime=args.realtime,
                                fmu_log=args.fmu_log, stop=args.stop, controller=args.controller)
    tm = summary.get("timing", {})
    ctl = tm.get("controller", {})
    if not args.quiet:
        parts = [f"{res.n_rows} rows ({res.sim_time:g} s) in {tm.get('wall_time_s') or 0:.2f} s wall"]
        if tm.get("real_time_factor"):
            parts.append(f"real-time factor {tm['real_time_factor']:.2f}")
        if ctl:
            parts.append(f"controller doStep p50 {ctl['doStep_p50_ms']:.3f} ms, p99 {ctl['doStep_p99_ms']:.3f} ms")
        if summary.get("catch_time") is not None:
            parts.append(f"catch at {summary['catch_time']:.3f} s")
        print(f"cosim run: {scn.name}: " + "; ".join(parts), file=sys.stderr)
        print(f"wrote {out}/" + ", ".join(summary.get("files", [])))
    if summary.get("write_error"):
        saved = "summary.json written" if "summary.json" in summary.get("files", []) else "no summary.json"
        print(f"cosim run: error: {summary['write_error']}; {saved}", file=sys.stderr)
        return 1
    if res.error is not None:
        print(f"cosim run: error: {res.error} (rows up to the failure are in {out}/result.csv)", file=sys.stderr)
        return 1
    if summary.get("interrupted"):
        print(f"cosim run: {summary['error']} at t = {res.sim_time:g} s; results so far in {out}/", file=sys.stderr)
        return 130
    return 0


def _ssp(args) -> int:
    from . import scenario as scenario_mod
    from .runner import resolve_fmus
    from .ssp import export_ssp

    scn = scenario_mod.load(args.scenario, args.set)
    paths = resolve_fmus(scn, args.fmu_dir, auto_build=not args.no_build, controller=args.controller)
    path, notes = export_ssp(scn, paths, args.out)
    print(f"wrote {path}")
    for n in notes:
        print(f"cosim ssp: note: {n}", file=sys.stderr)
    return 0


def _scenarios(args) -> int:
    from . import scenario as scenario_mod

    for name in scenario_mod.shipped_scenarios():
        scn = scenario_mod.load(name)
        print(f"{name:12s} {scn.duration:6g} s  {scn.description}")
    return 0


def parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="cosim", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    b = sub.add_parser("build", help="build the FMUs (RotaryPendulum.fmu, IHMPCController.fmu native, "
                                     "IHMPCControllerPy.fmu) into a folder")
    b.add_argument("--out", default="build", help="output folder (default: build/)")
    b.add_argument("--only", choices=("plant", "controller", "native", "python"),
                   help="build only the plant, both controllers, or one controller")
    b.add_argument("--set", action="append", default=[], metavar="controller.NAME=VALUE",
                   help="a native controller variant: structural values (controller.m=12, controller.R=0.2, "
                        "controller.preset=qube-servo2) are built in, others become start values; repeatable")
    b.add_argument("--platform", action="append", choices=("linux64", "darwin64", "win64"),
                   help="compile the native FMUs for this platform; repeatable (default: this machine's, and "
                        "win64 when MinGW-w64 is installed)")
    b.set_defaults(func=_build)

    r = sub.add_parser("run", help="run a scenario: result.csv, summary.json, figures")
    r.add_argument("scenario", nargs="?", default="paper",
                   help="a shipped scenario (paper, balance, ...; see `cosim scenarios`) or a .toml file "
                        "(default: paper)")
    r.add_argument("--out", help="output folder (default: results/<scenario>/)")
    r.add_argument("--order", choices=("gauss-seidel", "jacobi"),
                   help="stepping order (default: the scenario's, gauss-seidel in the shipped ones)")
    add_fmu_options(r)
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    r.add_argument("--quiet", "-q", action="store_true", help="no progress bar or timing line")
    r.add_argument("--realtime", type=float, metavar="SPEED",
                   help="pace the loop on the wall clock (1 = real time)")
    r.add_argument("--fmu-log", action="store_true", help="print the FMUs' log messages to stderr")
    r.set_defaults(func=_run)

    s = sub.add_parser("ssp", help="export the two FMUs, connections and parameters as an SSP 1.0 archive")
    s.add_argument("--scenario", default="paper", help="scenario whose parameters are exported (default: paper)")
    s.add_argument("--out", required=True, help="the .ssp file to write")
    add_fmu_options(s)
    s.set_defaults(func=_ssp)

    ls = sub.add_parser("scenarios", help="list the shipped scenarios")
    ls.set_defaults(func=_scenarios)

    from .bench import register as _reg_bench
    from .sweep import register as _reg_sweep

    _reg_sweep(sub)
    _reg_bench(sub)
    from .bridge.cli import register as _reg_bridge

    _reg_bridge(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    stop = StopRequest().install()  # from the start: a signal while loading is a stop request too
    try:
        args = parser().parse_args(argv)
    except BaseException:
        stop.restore()
        raise
    if args.command not in ("run", "bridge", "emulate"):  # the others install their own handlers (sweep) or none
        stop.restore()
        if stop():
            print(f"cosim {args.command}: interrupted by {stop.signal}", file=sys.stderr)
            return 130
    args.stop = stop
    try:
        return args.func(args)
    except UserError as e:
        if stop():  # e.g. a terminal's Ctrl-C also stopped the build of a missing FMU (a child process)
            print(f"cosim {args.command}: interrupted by {stop.signal} before the run", file=sys.stderr)
            return 130
        print(f"cosim {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except SimulationError as e:  # outside a run (e.g. while exporting); runs report it themselves
        print(f"cosim {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"cosim {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        stop.restore()


if __name__ == "__main__":
    sys.exit(main())
