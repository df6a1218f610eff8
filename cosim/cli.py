"""``cosim``: the command line.  Each subcommand parses its options and calls one function of
:mod:`cosim.api` (``build``, ``run``, ``ssp``, ``scenarios``; ``sweep``, ``bench``, ``bridge`` and
``emulate`` register their own options).

Errors a user can cause (a bad path, a bad value) end in one line on stderr and exit code 2.
A run whose FMU fails ends with a one-line message naming the FMU, the call and the time, the
results recorded so far written, and exit code 1; so does a failed build, with the compiler's message.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import BuildError, SimulationError, UserError
from .options import OneLineParser, add_fmu_options, scenario_argument, take_scenario
from .progress import reporting, stderr_lines
from .stopping import EarlyStop, StopRequest, restore_handlers

__all__ = ["main", "parser"]


def _one_line(e: BaseException) -> str:
    return " ".join(line.strip() for line in str(e).splitlines() if line.strip())


def _variant(items: list[str]) -> dict:
    """``--set controller.NAME=VALUE ...`` of ``cosim build`` -> {NAME: value}."""
    from .scenario import parse_value

    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        inst, dot, var = name.strip().partition(".")
        if not sep or not dot or inst != "controller" or not var:
            raise UserError(f"--set {item}: expected controller.NAME=VALUE (a native controller variant)")
        values[var] = parse_value(text)
    return values


def _build(args) -> int:
    from . import api

    variant = _variant(args.set)
    try:
        paths = api.build(args.out, only=args.only, variant=variant, platform=args.platform)
    except UserError as e:  # with a variant: its values
        if variant:
            raise UserError(f"--set: {e}") from None
        raise
    for path in paths:
        print(f"wrote {path}")
    return 0


def _run(args) -> int:
    from . import api

    scn = api.load_scenario(args.scenario, args.set)
    out = Path(args.out) if args.out else Path("results") / scn.name
    try:
        res, summary = api.run(scn, out=out, order=args.order, fmu_dir=args.fmu_dir, auto_build=not args.no_build,
                               progress=not args.quiet, figures=not args.no_figures, realtime=args.realtime,
                               fmu_log=args.fmu_log, stop=args.stop, controller=args.controller)
    except api.RunError as e:  # the rows so far are written: the messages below say where
        res, summary = e.result, e.summary
    if not args.quiet:
        print(f"cosim run: {scn.name}: " + "; ".join(_timing(res, summary)), file=sys.stderr)
        if summary.get("files"):  # the files written whole (a partial result.csv is the error's line)
            print(f"wrote {out}/" + ", ".join(summary["files"]))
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


def _timing(res, summary: dict) -> list[str]:
    tm = summary.get("timing", {})
    ctl = tm.get("controller", {})
    parts = [f"{res.n_rows} rows ({res.sim_time:g} s) in {tm.get('wall_time_s') or 0:.2f} s wall"]
    if tm.get("real_time_factor"):
        parts.append(f"real-time factor {tm['real_time_factor']:.2f}")
    if ctl:
        p50, p99 = ctl["doStep_p50_us"], ctl["doStep_p99_us"]
        parts.append(f"controller doStep p50 {p50:.1f} us, p99 {p99:.1f} us")
    if summary.get("catch_time") is not None:
        parts.append(f"catch at {summary['catch_time']:.3f} s")
    return parts


def _ssp(args) -> int:
    from . import api

    path, notes = api.ssp(take_scenario(args, "ssp"), out=args.out, overrides=args.set, fmu_dir=args.fmu_dir,
                          auto_build=not args.no_build, controller=args.controller)
    print(f"wrote {path}")
    for n in notes:
        print(f"cosim ssp: note: {n}", file=sys.stderr)
    return 0


def _scenarios(args) -> int:
    from . import api

    for name, scn in api.scenarios().items():
        print(f"{name:12s} {scn.duration:6g} s  {scn.description}")
    return 0


def parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="cosim", description="Co-simulation of the IHMPC pendulum FMUs: build, run, export, "
                       "sweep, study, benchmark, and drive a rig (or its emulator).")
    ap.add_argument("--version", action="version", version=f"cosim {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    b = sub.add_parser("build", help="build the FMUs (RotaryPendulum.fmu, IHMPCController.fmu native, "
                                     "IHMPCControllerPy.fmu) into a folder")
    b.add_argument("--out", default="build", help="output folder (default: build/)")
    b.add_argument("--only", choices=("plant", "controller", "native", "python"),
                   help="build only the plant, both controllers, or one controller")
    b.add_argument("--set", action="append", default=[], metavar="controller.NAME=VALUE",
                   help="a native controller variant: structural values (controller.m=12, controller.R=0.2, "
                        "controller.preset=qube-servo2) are built in, others become start values; repeatable")
    b.add_argument("--platform", action="append", choices=("linux64", "win64"),
                   help="compile the native FMUs for this platform; repeatable (default: this machine's, and "
                        "win64 when MinGW-w64 is installed)")
    b.set_defaults(func=_build)

    r = sub.add_parser("run", help="run a scenario: result.csv, summary.json, figures")
    r.add_argument("scenario", nargs="?", default="paper",
                   help="a shipped scenario (paper, balance, tracking: `cosim scenarios`) or a .toml file "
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
    scenario_argument(s)
    s.add_argument("--out", required=True, help="the .ssp file to write")
    add_fmu_options(s)
    s.set_defaults(func=_ssp)

    ls = sub.add_parser("scenarios", help="list the shipped scenarios")
    ls.set_defaults(func=_scenarios)

    from .bench import register as _reg_bench
    from .studies import register as _reg_study
    from .sweep import register as _reg_sweep

    _reg_sweep(sub)
    _reg_study(sub)
    _reg_bench(sub)
    from .bridge.cli import register as _reg_bridge

    _reg_bridge(sub)
    return ap


def main(argv: list[str] | None = None, early: EarlyStop | None = None) -> int:
    """The command line ``argv`` (default: ``sys.argv[1:]``); returns the exit code.  ``early``:
    the entry point's handlers, which recorded the signals received while the modules loaded."""
    stop = StopRequest().install()  # from the start: a signal while loading is a stop request too
    if early is not None:
        early.hand_over(stop)
    try:
        args = parser().parse_args(argv)
    except BaseException:
        stop.restore()
        raise
    replaced: dict = {}
    if args.command not in ("run", "bridge", "emulate"):  # the others install their own handlers (sweep) or none
        replaced = stop.as_keyboard_interrupt()  # SIGTERM/SIGHUP end them as Ctrl-C does: cleanup runs, exit 130
        if stop():
            restore_handlers(replaced)
            print(f"cosim {args.command}: interrupted by {stop.signal}", file=sys.stderr)
            return 130
    args.stop = stop
    try:
        with reporting(stderr_lines(f"cosim {args.command}")):  # builds and variants, as lines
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
    except BuildError as e:  # the compiler's message as it gave it
        print(f"cosim {args.command}: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # a file the command writes: a full disk, a folder where a file should go
        print(f"cosim {args.command}: error: cannot write {e.filename or 'its output'}: {e.strerror or e}; "
              "what was finished before is kept", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"cosim {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        restore_handlers(replaced)
        stop.restore()


if __name__ == "__main__":
    sys.exit(main())
