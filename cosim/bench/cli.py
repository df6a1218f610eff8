"""``cosim bench`` on the command line: the options, then one call of :func:`cosim.bench.run_bench`."""

from __future__ import annotations

import sys
from pathlib import Path


def _cli(args) -> int:
    from ..options import take_scenario
    from .report import format_table
    from .run import run_bench

    out = Path(args.out)
    s = run_bench(out_dir=out, scenario=take_scenario(args, "bench"), duration=args.duration, overrides=args.set,
                  fmu_dir=args.fmu_dir,
                  auto_build=not args.no_build, cpu=args.cpu, repeat=args.repeat,
                  log=(lambda m: print(m, file=sys.stderr)) if not args.quiet else (lambda m: None),
                  controllers=("native", "python") if args.controller == "native" else ("python",))
    print(format_table(s))
    print(f"wrote {out / 'bench.json'}")
    failed = [n for n, e in s["engines"].items() if "error" in e]
    return 1 if "ours" in failed or "ours_ssp" in failed else 0


def register(sub) -> None:
    """Add ``cosim bench`` to the CLI's subparsers."""
    from ..options import add_fmu_options, scenario_argument

    b = sub.add_parser("bench", help="time our master against libcosim, fmpy.ssp and ecos on the same FMUs")
    b.add_argument("--out", default="results/bench", help="output folder for bench.json (default results/bench/)")
    b.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's, 45 s for paper)")
    scenario_argument(b)
    add_fmu_options(b, "override, as in cosim run")
    b.add_argument("--cpu", type=int, help="CPU to pin every timed process to (default: the last one available)")
    b.add_argument("--repeat", type=int, default=3, help="runs of each engine; the fastest is reported (default 3)")
    b.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    b.set_defaults(func=_cli)
