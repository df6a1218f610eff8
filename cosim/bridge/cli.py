"""``cosim bridge`` and ``cosim emulate`` subcommands (registered into :mod:`cosim.cli`)."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from ..errors import UserError
from ..options import add_fmu_options


def _bridge(args) -> int:
    from .bridge import main_bridge

    return main_bridge(args)


def _emulate(args) -> int:
    return run_emulator(args)


def register(sub) -> None:
    b = sub.add_parser("bridge", help="drive a rig (or the emulator) from the controller FMU in real time",
                       description="Run the controller FMU against hardware on a 2 ms real-time loop: read the "
                                   "encoders, step the controller, write the voltage. Every sample goes to "
                                   "DIR/bridge.csv as the run goes; deadline statistics are printed at the end. "
                                   "Exit codes: 0 done, 1 controller failure, 2 bad input, 3 safety trip, "
                                   "4 hardware fault (timeout, watchdog), 130 stopped by SIGINT/SIGTERM.")
    b.add_argument("--hardware", required=True, metavar="URI",
                   help="udp://HOST:PORT (a custom rig or `cosim emulate`) or quanser:BOARD:ID "
                        "(quanser:q8_usb:0, quanser:qube_servo2_usb:0; options ?enable_do=N&reset=0)")
    b.add_argument("--fmu", metavar="PATH", help="the controller FMU (default: FMU_DIR/IHMPCController.fmu, "
                                                 "native, built if missing)")
    b.add_argument("--duration", type=float, default=60.0, metavar="S", help="seconds to run (default 60)")
    b.add_argument("--out", default="results/bridge", metavar="DIR",
                   help="folder of bridge.csv and bridge_summary.json (default results/bridge)")
    b.add_argument("--set", action="append", default=[], metavar="controller.NAME=VALUE",
                   help="a controller FMU parameter (controller.start_mode=1, controller.m=12); repeatable")
    b.add_argument("--rig", choices=("srv02-rotpen", "qube-servo2"),
                   help="rig data: encoders, alpha sign, voltage limit and the controller's preset "
                        "(default: from the hardware, srv02-rotpen unless a QUBE board)")
    b.add_argument("--theta-ref", type=float, default=0.0, metavar="RAD", help="arm set point (rad, default 0)")
    b.add_argument("--v-max", type=float, metavar="V", help="voltage clip (default: the rig's v_max)")
    b.add_argument("--theta-limit", type=float, default=90.0, metavar="DEG",
                   help="trip when |theta| exceeds this (deg, default 90; 0 = off)")
    b.add_argument("--alpha-limit", type=float, default=40.0, metavar="DEG",
                   help="trip when the pendulum is this far from upright in balance mode (deg, default 40; 0 = off)")
    b.add_argument("--timeout", type=float, default=0.02, metavar="S",
                   help="hardware read timeout (s, default 0.02): no answer is a fault")
    b.add_argument("--watchdog", type=float, default=0.05, metavar="S",
                   help="rig-side watchdog timeout requested from the hardware (s, default 0.05)")
    b.add_argument("--spin", type=float, default=600.0, metavar="US",
                   help="busy-wait this long before each deadline (us, default 600): sleep overshoot on a VM "
                        "reaches a few hundred us")
    b.add_argument("--priority", type=int, metavar="PRIO", help="try SCHED_FIFO at this priority (1-99)")
    b.add_argument("--cpu", metavar="LIST", help="try to pin the loop to these CPUs (e.g. 1 or 0,1)")
    add_fmu_options(b, set_option=False)  # without --fmu: the controller FMU from FMU_DIR
    b.set_defaults(func=_bridge)

    e = sub.add_parser("emulate", help="emulate a rig: the plant FMU behind the bridge's UDP protocol",
                       description="Serve the plant FMU, stepped at 2 ms on the wall clock, as a rig on UDP: "
                                   "encoder counts out, voltage in (held between commands), 0 V when no command "
                                   "arrives within the watchdog timeout; each new session starts from the plant's "
                                   "initial state (--keep-state: from where the last one left it). Prints its last "
                                   "received voltage on exit.")
    e.add_argument("--listen", default="udp://127.0.0.1:5005", metavar="udp://HOST:PORT",
                   help="address to listen on (default udp://127.0.0.1:5005; port 0 = any free port, printed)")
    e.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --listen address")
    e.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a plant FMU parameter (alpha0=0.05, theta0=0, Beq=0.015, noise_alpha=7e-4); repeatable")
    e.add_argument("--fmu", metavar="PATH", help="the plant FMU (default: FMU_DIR/RotaryPendulum.fmu)")
    e.add_argument("--rig", default="srv02-rotpen", choices=("srv02-rotpen", "qube-servo2"),
                   help="rig data: encoders, alpha sign, voltage limit, physical parameters")
    e.add_argument("--encoder-theta", type=int, metavar="N", help="arm encoder counts per revolution")
    e.add_argument("--encoder-alpha", type=int, metavar="N", help="pendulum encoder counts per revolution")
    e.add_argument("--alpha-sign", type=int, choices=(-1, 1), help="pendulum encoder direction")
    e.add_argument("--step", type=float, default=0.002, metavar="S", help="plant step (s, default 0.002)")
    e.add_argument("--watchdog", type=float, default=0.05, metavar="S",
                   help="default watchdog timeout (s, default 0.05; a bridge may request another at ENABLE)")
    e.add_argument("--max-age", type=float, default=0.010, metavar="S",
                   help="reject a WRITE arriving later than this after the READ it answers (s, default 0.01)")
    e.add_argument("--v-max", type=float, metavar="V", help="amplifier limit, in (0, 12] (V, default: the rig's)")
    e.add_argument("--session-timeout", type=float, default=5.0, metavar="S",
                   help="a session with no datagram for this long is over and another may ENABLE (s, default 5)")
    e.add_argument("--duration", type=float, metavar="S", help="exit after this many seconds (default: run until "
                                                               "SIGINT/SIGTERM)")
    e.add_argument("--status", metavar="FILE", help="write a JSON status (counters, last voltage) here, "
                                                    "every 0.5 s and on exit")
    e.add_argument("--priority", type=int, metavar="PRIO", help="try SCHED_FIFO at this priority (1-99)")
    e.add_argument("--keep-state", action="store_true",
                   help="a new session goes on from the pendulum's state at the end of the last one (default: each "
                        "session after the first resets the plant to its initial state)")
    add_fmu_options(e, set_option=False, controller=False)
    e.set_defaults(func=_emulate)


def run_emulator(args) -> int:
    from plant_fmu.parameters import PendulumParameters

    from .. import fmus
    from ..runner import check_plant_values
    from ..scenario import parse_value
    from ..stopping import STOP_SIGNALS
    from . import bounds
    from . import protocol as P
    from .backends import EncoderMap
    from .emulator import Emulator

    try:
        host, port = P.parse_udp_uri(args.listen)
    except ValueError as e:
        raise UserError(str(e)) from None
    if host not in ("127.0.0.1", "localhost", "::1") and not args.allow_remote:
        raise UserError(f"--listen {args.listen}: the emulator binds to loopback only unless --allow-remote is given")
    params = {}
    for ov in args.set:
        if "=" not in ov:
            raise UserError(f"--set {ov}: expected NAME=VALUE (a plant FMU parameter, e.g. alpha0=0.05)")
        k, v = ov.split("=", 1)
        k = k.strip()
        if k.startswith("plant."):
            k = k[len("plant."):]
        params[k] = parse_value(v)
    try:
        rig = PendulumParameters.preset(args.rig)
    except ValueError as e:
        raise UserError(str(e)) from None
    enc = EncoderMap(rig.encoder_theta if args.encoder_theta is None else args.encoder_theta,
                     rig.encoder_alpha if args.encoder_alpha is None else args.encoder_alpha,
                     rig.alpha_sign if args.alpha_sign is None else args.alpha_sign)
    if args.duration is not None:
        bounds.check("--duration", args.duration, "emulate_duration")
    if args.priority is not None:
        bounds.check("--priority", args.priority)
    fmu = Path(args.fmu) if args.fmu else fmus.resolve(fmus.PLANT_FMU, args.fmu_dir, auto_build=not args.no_build)
    if not fmu.is_file():
        raise UserError(f"FMU not found: {fmu}")
    if rig.name != "srv02-rotpen":  # the plant FMU's physical parameters default to the SRV02 rig
        for k, v in rig.physical().items():
            params.setdefault(k, v)
    if args.v_max is not None and bounds.check("--v-max", args.v_max) > rig.v_max:
        raise UserError(f"--v-max {args.v_max:g} V is above the {rig.name} rig's amplifier limit of {rig.v_max:g} V")
    check_plant_values(params, lambda k: f"--set {k}")
    emu = Emulator(fmu, host, port, parameters=params, encoder=enc, step=args.step, watchdog=args.watchdog,
                   max_age=args.max_age, v_max=rig.v_max if args.v_max is None else args.v_max,
                   session_timeout=args.session_timeout, status_path=args.status, log=sys.stderr,
                   keep_state=args.keep_state)
    for sig in STOP_SIGNALS:
        signal.signal(sig, emu.request_stop)
    if getattr(args, "stop", None) is not None and args.stop():  # a signal while the plant was loading
        emu.request_stop()
    if args.priority:
        from ..clock import apply_priority

        for note in apply_priority(args.priority):
            print(f"cosim emulate: note: {note}", file=sys.stderr, flush=True)
    print(f"cosim emulate: listening on udp://{emu.host}:{emu.port}", flush=True)
    try:
        emu.serve(args.duration)
    finally:
        emu.close()
    s = emu.status()
    last = s["last_received_voltage"]
    rejected = {k: v for k, v in s.items() if k.startswith("rejected_") and v}
    print(f"cosim emulate: stopped at plant time {s['plant_time']:.3f} s; last received voltage "
          f"{'none' if last is None else f'{last:.6g}'} V; applied {s['voltage_applied']:.6g} V; "
          f"{s['reads']} reads, {s['writes']} writes, {s['watchdog_trips']} watchdog trips; rejected "
          + (", ".join(f"{k[9:]} {v}" for k, v in rejected.items()) or "none"), flush=True)
    return 0
