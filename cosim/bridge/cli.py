"""``cosim bridge`` and ``cosim emulate`` subcommands (registered into :mod:`cosim.cli`)."""

from __future__ import annotations


def _bridge(args) -> int:
    from .bridge import main_bridge

    return main_bridge(args)


def _emulate(args) -> int:
    from .emulator import run_emulator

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
    b.add_argument("--controller", choices=("native", "python"), default="native",
                   help="without --fmu: the native controller (default; structural --set values build a "
                        "variant) or the Python one (IHMPCControllerPy.fmu)")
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
    b.add_argument("--fmu-dir", default="build", help="folder of the FMUs (default build/)")
    b.add_argument("--no-build", action="store_true", help="do not build a missing FMU")
    b.set_defaults(func=_bridge)

    e = sub.add_parser("emulate", help="emulate a rig: the plant FMU behind the bridge's UDP protocol",
                       description="Serve the plant FMU, stepped at 2 ms on the wall clock, as a rig on UDP: "
                                   "encoder counts out, voltage in (held between commands), 0 V when no command "
                                   "arrives within the watchdog timeout. Prints its last received voltage on exit.")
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
    e.add_argument("--fmu-dir", default="build", help="folder of the FMUs (default build/)")
    e.add_argument("--no-build", action="store_true", help="do not build a missing FMU")
    e.set_defaults(func=_emulate)
