"""The command-line options shared by the commands that run the FMUs, declared once."""

from __future__ import annotations

import argparse
import sys

from .errors import UserError


def add_fmu_options(p: argparse.ArgumentParser, set_help: str | None = None, *, controller: bool = True,
                    set_option: bool = True) -> None:
    """``--set``, ``--fmu-dir``, ``--no-build`` and ``--controller``: the options of every command that
    runs the FMUs (the bridge and the emulator declare their own ``--set``; the emulator runs no controller)."""
    if set_option:
        p.add_argument("--set", action="append", default=[], metavar="INSTANCE.NAME=VALUE",
                       help=set_help or "override a parameter (controller.m=12, plant.Beq_scale=1.5), a scenario "
                                        "key (scenario.duration=10) or a signal field "
                                        "(signal.theta_ref.amplitude=0.2); repeatable")
    p.add_argument("--fmu-dir", default="build", help="folder of the FMUs (default: build/); missing project "
                                                      "FMUs are built there")
    p.add_argument("--no-build", action="store_true", help="do not build missing shipped FMUs: fail instead "
                                                          "(controller variants are still built from their design)")
    if controller:
        p.add_argument("--controller", choices=("native", "python"), default="native",
                       help="the controller FMU: native (IHMPCController.fmu, C with DAQP; default) or python "
                            "(IHMPCControllerPy.fmu, the pythonfmu reference); on the native one, structural "
                            "values (--set controller.m=12, weights, model) build a variant, cached in "
                            "FMU_DIR/variants/")


class OneLineParser(argparse.ArgumentParser):
    """Bad options are one line (and exit 2), like every other bad input: the usage is one
    ``--help`` away."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def scenario_argument(p: argparse.ArgumentParser, default: str | None = "paper") -> None:
    """The scenario, positional as in every command (``cosim run paper``, ``cosim ssp paper --out ...``);
    ``--scenario NAME`` still works, deprecated (a note says so)."""
    p.add_argument("scenario", nargs="?" if default else None, default=default,
                   help="a shipped scenario (paper, balance, tracking: `cosim scenarios`) or a .toml file"
                        + (f" (default: {default})" if default else ""))
    p.add_argument("--scenario", dest="scenario_option", metavar="SCENARIO", help=argparse.SUPPRESS)


def take_scenario(args, command: str) -> str:
    """The scenario of ``args`` (positional or the deprecated ``--scenario``)."""
    old = getattr(args, "scenario_option", None)
    if old is None:
        return args.scenario
    if args.scenario not in (None, "paper") and args.scenario != old:
        raise UserError(f"two scenarios: {args.scenario} and --scenario {old}; give one (positional)")
    print(f"cosim {command}: note: --scenario is deprecated; give the scenario first: cosim {command} {old} ...",
          file=sys.stderr)
    return old
