"""``cosim study domain``: the command line of :func:`cosim.studies.run_domain`."""

from __future__ import annotations

import re
import sys

from ..errors import UserError
from .controllers import BLOCKS


def _numbers(option: str, text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{option} {text}: expected numbers separated by commas, e.g. 0.5,1,2") from None


def _domain(args) -> int:
    from .domain import DomainSettings
    from .domain_run import run_domain

    if args.scheduler and not re.match(r"^[a-z]+://", args.scheduler):
        raise UserError(f"--scheduler {args.scheduler}: expected an address like tcp://HOST:PORT")
    settings = DomainSettings(size=args.size, du_max=_numbers("--du-max", args.du_max),
                              u_max=_numbers("--u-max", args.u_max),
                              controllers=tuple(c.strip() for c in args.controllers.split(",")),
                              duration=args.duration, limits_size=args.limits_size)
    res = run_domain(settings, out=args.out, workers=args.workers, scheduler=args.scheduler,
                     progress=not args.quiet, figures=not args.no_figures, loop=args.loop, fmu_dir=args.fmu_dir,
                     auto_build=not args.no_build)
    print(f"cosim study domain: {res.ran} tasks run, {res.skipped} already done; {res.wall_time:.1f} s",
          file=sys.stderr)
    for a in res.areas:
        du = "-" if a["du_max"] is None else f"{a['du_max']:g}"
        print(f"  {a['label']:22s} du {du:>4s} V  u {a['u_max']:g} V: area {a['area']:7.1f} deg x rad/s "
              f"({a['held']}/{a['points']} held, first QP failed at {a['first_qp_failed']})", file=sys.stderr)
    print(f"wrote {res.out_dir}/" + ", ".join(p.name for p in res.files))
    if res.infra:
        print(f"cosim study domain: error: {res.infra} tasks could not run (a worker failed); rerun the same "
              "command to retry them", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    """Add ``cosim study`` (and its studies) to the CLI's subparsers."""
    study = sub.add_parser("study", help="studies on top of the sweep machinery (domain of attraction)")
    kinds = study.add_subparsers(dest="study", required=True, parser_class=type(study))
    d = kinds.add_parser("domain", help="domain of attraction in balance mode: which initial states each "
                                        "controller catches and holds, against the input limits")
    d.add_argument("--size", type=int, default=41, help="points per axis: alpha0 in [-30, 30] deg x alpha_dot0 "
                                                        "in [-6, 6] rad/s (default 41)")
    d.add_argument("--limits-size", type=int, metavar="N", help="points per axis at the other limits (the "
                   "small multiples; default: --size)")
    d.add_argument("--du-max", default="0.5,1,2", metavar="V,...", help="move limits |du| <= V (default 0.5,1,2)")
    d.add_argument("--u-max", default="12,5", metavar="V,...", help="input limits |u| <= V (default 12,5)")
    d.add_argument("--controllers", default=",".join(BLOCKS), metavar="NAME,...",
                   help=f"of {', '.join(BLOCKS)} (default: all)")
    d.add_argument("--duration", type=float, default=5.0, help="simulated seconds of each point (default 5)")
    d.add_argument("--out", default="results/domain", help="output folder (default results/domain/); rerun "
                                                           "to resume")
    d.add_argument("--workers", type=int, help="local worker processes (default: the CPUs available)")
    d.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask distributed scheduler")
    d.add_argument("--loop", choices=("native", "python"), default="native",
                   help="native: the plant and controller FMUs in the C loop (the controller in Python "
                        "against the plant FMU for a law without a native build); python: the Python "
                        "library's closed loop, the reference (default native)")
    d.add_argument("--fmu-dir", default="build", help="folder of the FMUs (default build/)")
    d.add_argument("--no-build", action="store_true", help="fail instead of building a missing FMU")
    d.add_argument("--no-figures", action="store_true", help="skip domain.png and domain_limits.png")
    d.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    d.set_defaults(func=_domain)
