"""``cosim``: the command line.  Each subcommand maps onto one function of the package.

Errors a user can cause (a bad path, a bad value) end in one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


class UserError(Exception):
    """An error in what the user asked for: reported in one line, exit code 2."""


def _build(args) -> int:
    from plant_fmu.build import BuildError, build_fmu

    try:
        path = build_fmu(Path(args.out))
    except BuildError as e:
        raise UserError(str(e)) from None
    print(f"wrote {path}")
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="cosim", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build the FMUs (RotaryPendulum.fmu) into a folder")
    b.add_argument("--out", default="build", help="output folder (default: build/)")
    b.set_defaults(func=_build)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except UserError as e:
        print(f"cosim {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cosim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
