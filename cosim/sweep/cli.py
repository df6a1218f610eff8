"""``cosim sweep``: the command line (registration and handler) of :func:`cosim.sweep.run_sweep`."""

from __future__ import annotations

import re
import sys
from pathlib import Path

from ..errors import UserError
from ..metric_settings import DEFAULT_FALL_DEG, DEFAULT_TRANSIENT
from ..options import add_fmu_options


def _cli(args) -> int:  # SIGTERM stops it like Ctrl-C: cosim.cli.main sees to that for every such command
    from .run import run_sweep
    from .spec import parse_grid, parse_random

    grid = [parse_grid(g) for g in args.grid]
    random = [parse_random(r) for r in args.random]
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler and not re.match(r"^[a-z]+://", args.scheduler):
        raise UserError(f"--scheduler {args.scheduler}: expected an address like tcp://HOST:PORT")
    out = Path(args.out) if args.out else Path("results") / f"sweep-{Path(args.scenario).stem}"
    res = run_sweep(args.scenario, grid=grid, random=random, samples=args.samples, seed=args.seed,
                    duration=args.duration, out=out, workers=args.workers, scheduler=args.scheduler,
                    overrides=args.set, fmu_dir=args.fmu_dir, auto_build=not args.no_build,
                    progress=not args.quiet, figures=not args.no_figures, transient=args.transient,
                    fall_angle_deg=args.fall_angle, retry_failed=args.retry_failed, controller=args.controller)
    print(f"wrote {res.csv_path}" + "".join(f", {p.name}" for p in res.figures))
    n = len(res.points)
    print(f"cosim sweep: {n} points: {res.ran} run, {res.skipped} already done, {res.failed} failed, "
          f"{res.fell} fell; {res.wall_time:.1f} s", file=sys.stderr)
    if res.infra:  # failed counts them too
        more = res.failed - res.infra
        print(f"cosim sweep: error: {res.infra} of {n} points could not run (a worker process failed; see the error "
              "column); rerun the same command to retry them" + (f"; {more} more failed" if more else ""),
              file=sys.stderr)
        return 1
    if res.failed:
        print(f"cosim sweep: error: {res.failed} of {n} points failed (see the error column of {res.csv_path}); "
              "--retry-failed reruns them", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    """Add ``cosim sweep`` to the CLI's subparsers."""
    s = sub.add_parser("sweep", help="run a scenario many times: parameter grid x Monte Carlo, local pool or Dask",
                       description="Each point is one full co-simulation with --set-style overrides. "
                                   "DIST: uniform(a,b), normal(mu,sigma), lognormal(mu,sigma), loguniform(a,b), "
                                   "randint(a,b), choice(v1,v2,...).")
    s.add_argument("scenario", help="a shipped scenario (paper, balance, tracking: `cosim scenarios`) or a .toml")
    s.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="swept parameter and its values (or A:B:STEP), names as in --set; repeatable (cartesian)")
    s.add_argument("--random", action="append", default=[], metavar="NAME=DIST",
                   help="random parameter, e.g. plant.Beq_scale=uniform(0.5,2); repeatable")
    s.add_argument("--samples", type=int, help="random draws per grid point (default 1)")
    s.add_argument("--seed", type=int, default=0, help="seed of the random draws (default 0)")
    s.add_argument("--duration", type=float, help="simulated seconds of each point (default: the scenario's)")
    s.add_argument("--out", help="output folder (default results/sweep-<scenario>/); rerun to resume")
    s.add_argument("--workers", type=int, help="local worker processes (default: the CPUs available)")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask distributed scheduler")
    add_fmu_options(s, "override for every point, as in cosim run (e.g. controller.tuning=paper)")
    s.add_argument("--transient", type=float, default=DEFAULT_TRANSIENT,
                   help=f"s after each set-point change left out of the steady state (default {DEFAULT_TRANSIENT})")
    s.add_argument("--fall-angle", type=float, default=DEFAULT_FALL_DEG, metavar="DEG",
                   help=f"|alpha| after the catch that counts as fallen (default {DEFAULT_FALL_DEG:g} deg)")
    s.add_argument("--retry-failed", action="store_true", help="rerun points recorded with an error")
    s.add_argument("--no-figures", action="store_true", help="skip figure7.png and robustness.png")
    s.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    s.set_defaults(func=_cli)
