"""``cosim emulate``: the plant FMU behind the bridge's UDP protocol, on the wall clock.

The emulated rig behaves like a real one seen from the bridge: encoder counts (arm: 0 at the
initial arm angle's zero; pendulum: 0 hanging down), a voltage held between commands, an
amplifier that must be enabled, and a watchdog, armed by the first WRITE of a session: no valid
WRITE within ``watchdog`` s sets 0 V, latched: the session's later WRITEs are refused and counted
(``rejected_expired``; a non-zero one answered with a STATE flagged watchdog expired), and a resent
ENABLE of the session does not clear it; a new session's ENABLE does.  A session is bound to the
source (address, port) of the ENABLE that opened it: its datagrams from any other source are refused
(flag WRONG_SOURCE) and counted (``rejected_wrong_source``), never answered with the rig's state,
never applied.

Each new session starts from the plant's initial state (``--set alpha0=...``): the plant is reset
(fmi2Reset) at the ENABLE of every session after the first, unless ``keep_state`` (``--keep-state``:
a session goes on from where the last one left the pendulum).

Timing: the plant (RotaryPendulum.fmu, fmpy) is frozen from a session's ENABLE until its first
WRITE (a bridge takes a while to load its controller) and from its DISABLE on; in between plant
time follows the monotonic wall clock.  The plant steps at most ``step`` (2 ms) at a time, and each step is cut
at the arrival of a datagram: a READ is answered with the counts of the state at its arrival, a
WRITE's voltage acts from its arrival (held, zero-order, until the next one), as on a real rig.
Request/response: the bridge's clock is the only sample clock.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import socket
import threading
import time
from pathlib import Path

from ..errors import UserError
from . import bounds
from . import protocol as P
from .backends import EncoderMap

DEFAULTS = {"step": 0.002, "watchdog": 0.05, "max_age": 0.010, "v_max": 12.0}
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1  # the protocol's encoder counts


def _where(src: tuple) -> str:
    host = f"[{src[0]}]" if ":" in src[0] else src[0]
    return f"{host}:{src[1]}"


class Emulator:
    """One emulated rig on a UDP socket.  ``plant``: a :class:`cosim.fmu.FMUComponent` path.

    ``parameters``: plant FMU start values (``alpha0``, ``Beq``, noise, ...).
    """

    def __init__(self, fmu_path: str | Path, host: str = "127.0.0.1", port: int = 0, *,
                 parameters: dict | None = None, encoder: EncoderMap | None = None, step: float = 0.002,
                 watchdog: float = 0.05, max_age: float = 0.010, v_max: float = 12.0,
                 session_timeout: float = 5.0, status_path: str | Path | None = None, log=None,
                 keep_state: bool = False):
        from ..fmu import FMUComponent

        self.keep_state = keep_state
        self.step = bounds.check("--step", step)
        self.watchdog_default = bounds.check("--watchdog", watchdog)
        self.max_age = bounds.check("--max-age", max_age)
        self.v_max = bounds.check("--v-max", v_max)
        self.session_timeout = bounds.check("--session-timeout", session_timeout)
        self.enc = encoder or EncoderMap()
        for option, n in (("--encoder-theta", self.enc.counts_theta), ("--encoder-alpha", self.enc.counts_alpha)):
            bounds.check(option, n, "encoder", integer=True)
        self.status_path = Path(status_path) if status_path else None
        if self.status_path is not None:
            try:  # an unwritable status file is bad input now, not a crash half a second into the run
                self.status_path.write_text("{}")
            except OSError as e:
                raise UserError(f"--status {self.status_path}: cannot write: {e.strerror}") from None
        self.log = log
        self.comp = FMUComponent(fmu_path, "emulated_plant")
        try:
            for var, causality in (("Vm", "input"), ("theta", "output"), ("alpha", "output")):
                try:
                    self.comp.check(var, (causality,), f"an {causality}")
                except UserError:
                    raise UserError(f"--fmu {fmu_path}: not a pendulum plant FMU (no {causality} {var!r})") from None
            self.parameters = dict(parameters or {})
            for name in self.parameters:
                self.comp.check(name, ("parameter", "input"), "a parameter of the plant")
            self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
            try:
                self.sock.bind((host, port))
            except OSError as e:
                self.sock.close()
                raise UserError(f"cannot listen on udp://{host}:{port}: {e.strerror}") from None
            self.sock.setblocking(False)
            self.host, self.port = self.sock.getsockname()[:2]
            try:
                self._init_plant()
            except BaseException:
                self.sock.close()
                raise
        except BaseException:
            self.comp.close()  # removes the extracted FMU
            raise
        # session state
        self.session: int | None = None
        self.peer: tuple | None = None  # the source (P.source) the session is bound to
        self.warned_sources: set[tuple] = set()  # wrong sources already logged in this session
        self.enabled = False
        self.watchdog = self.watchdog_default
        self.seq_filter = P.SeqFilter()
        self.out_seq = 0  # seq of the session's STATEs
        self.refusal_seq = 0  # seq of refusals: refused senders never move the session's numbers
        self.voltage = 0.0  # applied
        self.last_received: float | None = None  # value of the last accepted WRITE
        self.voltage_at_disable: float | None = None  # applied voltage when the last DISABLE arrived
        self.last_write = 0.0
        self.last_heard = 0.0  # arrival of the session's last valid datagram
        self.used_sessions: set[int] = set()  # session ids are single-use: a replayed old session is refused
        self.last_read_seq = None
        self.last_read_time = 0.0
        self.watchdog_expired = False
        self.running = False
        self.t_start = 0.0
        self.next_step = 0.0
        self.stats = {"datagrams": 0, "reads": 0, "writes": 0, "enables": 0, "disables": 0, "rejected_garbage": 0,
                      "rejected_duplicate": 0, "rejected_out_of_order": 0, "rejected_late": 0,
                      "rejected_foreign": 0, "rejected_wrong_source": 0, "rejected_disabled": 0, "rejected_invalid": 0,
                      "rejected_expired": 0,
                      "refused_busy": 0, "refused_used_session": 0, "plant_resets": 0,
                      "refused_bad_request": 0, "watchdog_trips": 0, "status_write_failures": 0, "steps": 0,
                      "step_late": 0}
        self._stop = False
        self._serving = threading.Lock()  # held by serve(): close() waits for it before freeing the plant

    # ---------------------------------------------------------------- plant
    def _init_plant(self):
        self.comp.instantiate()
        self._start_plant()

    def reset_plant(self) -> None:
        """The plant back to its initial state (fmi2Reset, then the start values and initialization
        again): what each new session meets unless ``keep_state``."""
        c = self.comp
        c._call("fmi2Reset", c.fmu.reset)
        c.stepping = False
        self._start_plant()
        self.stats["plant_resets"] += 1

    def _start_plant(self):
        from ..errors import SimulationError

        c = self.comp
        c.setup_experiment(0.0)
        for k, v in self.parameters.items():
            c.set_value(k, v, f"--set {k}")
        self._vin = c.port(["Vm"], "set")
        self._out = c.port(["theta", "alpha"], "get")
        self._stepper = c.make_stepper()
        try:
            c.enter_initialization_mode()
            c.exit_initialization_mode()
        except SimulationError as e:  # the values given were refused by the plant itself: bad input
            raise UserError(f"the plant refused its parameters: {e}") from None
        self.t_plant = 0.0
        theta, alpha = (float(x) for x in self._out.get())
        try:
            counts = self.enc.counts(theta, alpha)
        except (OverflowError, ValueError):
            counts = (math.inf, math.inf)
        if not all(INT32_MIN <= c <= INT32_MAX for c in counts):
            raise UserError(f"the initial angles (theta {theta:g} rad, alpha {alpha:g} rad) do not fit the "
                            "rig's 32-bit encoder counts")
        self._refresh_counts()

    def _refresh_counts(self):
        theta, alpha = self._out.get()
        self.counts = tuple(max(INT32_MIN, min(INT32_MAX, c)) for c in self.enc.counts(float(theta), float(alpha)))

    def advance(self, now: float) -> None:
        """Step the plant up to wall time ``now`` at the held voltage, cut to 0 V at the watchdog
        time if no valid WRITE came in time (also across a stall of the emulator itself)."""
        if not self.running:
            return
        if self.enabled and not self.watchdog_expired and now - self.last_write > self.watchdog:
            self._integrate(self.last_write + self.watchdog)
            self.voltage, self.watchdog_expired = 0.0, True
            self.stats["watchdog_trips"] += 1
            if self.log:
                print(f"cosim emulate: watchdog: no command for {self.watchdog * 1e3:.0f} ms; 0 V", file=self.log,
                      flush=True)
        self._integrate(now)

    def _integrate(self, now: float) -> None:
        """Steps of at most ``step`` up to wall time ``now`` at the held voltage."""
        target = now - self.t_start
        if target - self.t_plant < 1e-7:
            return
        self._vin.values[0] = self.voltage
        self._vin.set()
        while self.t_plant < target - 1e-7:
            h = min(self.step, target - self.t_plant)
            self._stepper(self.t_plant, h)
            self.t_plant = self.t_plant + h  # as the FMU adds it: currentCommunicationPoint + h
            self.stats["steps"] += 1
        self._refresh_counts()
        self.next_step = now + self.step

    # ---------------------------------------------------------------- protocol
    def _flags(self) -> int:
        f = 0
        if self.enabled:
            f |= P.Flag.ENABLED
        if self.watchdog_expired:
            f |= P.Flag.WATCHDOG
        if self.running:
            f |= P.Flag.RUNNING
        return int(f)

    def _reply(self, ack: int, addr) -> None:
        """The session's STATE: counts, applied voltage, flags."""
        self.out_seq = (self.out_seq + 1) & 0xFFFFFFFF
        self._send(P.pack(P.Msg.STATE, self.session or 0, self.out_seq, ack, *self.counts, self.voltage,
                          self._flags()), addr)

    def _refuse(self, m: P.Message, addr, flag: P.Flag) -> None:
        """A refusal: a STATE with only ``flag``, which tells the refused sender nothing of the rig's
        state (no counts, no voltage) and has its own sequence numbers."""
        self.refusal_seq = (self.refusal_seq + 1) & 0xFFFFFFFF
        self._send(P.pack(P.Msg.STATE, m.session, self.refusal_seq, m.seq, 0, 0, 0.0, int(flag)), addr)

    def _send(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass

    def _wrong_source(self, m: P.Message, addr) -> None:
        """A datagram of the session from a source other than the one that opened it: counted,
        refused (a STATE is never answered), logged once per source (for up to 16) and session."""
        self.stats["rejected_wrong_source"] += 1
        src = P.source(addr)
        if self.log and src not in self.warned_sources and len(self.warned_sources) < 16:  # a flood logs 16 lines
            self.warned_sources.add(src)
            print(f"cosim emulate: refused a datagram of session {m.session:#010x} from {_where(src)}: the "
                  f"session is bound to {_where(self.peer)}", file=self.log, flush=True)
        if m.type != P.Msg.STATE:
            self._refuse(m, addr, P.Flag.WRONG_SOURCE)

    def session_active(self, now: float) -> bool:
        """A session holds the rig from its ENABLE until its DISABLE, or until none of its datagrams
        has arrived for ``session_timeout`` s (a controller side that died)."""
        return self.enabled and now - self.last_heard <= self.session_timeout

    def _enable(self, m: P.Message, addr, now: float) -> None:
        st = self.stats
        active = self.session_active(now)
        if m.session != self.session and active:
            st["refused_busy"] += 1  # the rig belongs to the running session
            self._refuse(m, addr, P.Flag.BUSY)
            return
        if m.session in self.used_sessions and not (m.session == self.session and active):
            st["refused_used_session"] += 1  # a replayed capture of an old session
            self._refuse(m, addr, P.Flag.USED_SESSION)
            return
        wd = m.value
        lo, hi = P.WATCHDOG_RANGE
        if not (wd == 0.0 or (math.isfinite(wd) and lo <= wd <= hi)):
            st["refused_bad_request"] += 1
            self._refuse(m, addr, P.Flag.BAD_REQUEST)
            return
        st["enables"] += 1
        self.advance(now)
        if m.session == self.session and self.watchdog_expired:  # a resent ENABLE does not clear the trip
            self.last_heard = now
            self._reply(m.seq, addr)
            return
        if m.session != self.session:  # a new session: the plant waits for its first WRITE
            self.running = False
            if self.session is not None and not self.keep_state:  # and starts where the first one did
                self.reset_plant()
        self.used_sessions.add(m.session)
        if m.session != self.session:
            self.warned_sources = set()
        self.session, self.peer, self.enabled = m.session, P.source(addr), True
        self.seq_filter.reset(m.seq)
        self.watchdog = wd or self.watchdog_default
        self.voltage, self.last_write, self.last_heard, self.watchdog_expired = 0.0, now, now, False
        self.last_read_seq = None
        self._reply(m.seq, addr)

    def handle(self, data: bytes, addr, now: float) -> None:
        st = self.stats
        st["datagrams"] += 1
        try:
            m = P.decode(data)
        except P.ProtocolError:
            st["rejected_garbage"] += 1
            return
        if self.session is not None and m.session == self.session and P.source(addr) != self.peer:
            self._wrong_source(m, addr)  # before anything of the session is looked at or changed
            return
        if m.type == P.Msg.ENABLE:
            if m.session == self.session and not self.seq_filter.accept(m.seq):
                st["rejected_duplicate" if m.seq == self.seq_filter.last else "rejected_out_of_order"] += 1
                return
            self._enable(m, addr, now)
            return
        if m.type == P.Msg.STATE or self.session is None or m.session != self.session:
            st["rejected_foreign"] += 1
            return
        f = self.seq_filter
        dup, ooo = f.duplicate, f.out_of_order
        if not f.accept(m.seq):
            st["rejected_duplicate"] += f.duplicate - dup
            st["rejected_out_of_order"] += f.out_of_order - ooo
            return
        self.last_heard = now
        if m.type == P.Msg.READ:
            st["reads"] += 1
            self.advance(now)
            self.last_read_seq, self.last_read_time = m.seq, now
            self._reply(m.seq, addr)
        elif m.type == P.Msg.WRITE:
            if not self.enabled:
                st["rejected_disabled"] += 1
                return
            self.advance(now)  # the previous voltage acted until now; the watchdog may have expired
            if self.watchdog_expired:  # latched: 0 V until the session ends and a new ENABLE opens one
                st["rejected_expired"] += 1
                if m.value != 0.0:  # (0 V is what the rig applies: nothing to tell)
                    self._reply(m.seq, addr)
                return
            if not math.isfinite(m.value):
                st["rejected_invalid"] += 1
                return
            stale = m.ack != self.last_read_seq or now - self.last_read_time > self.max_age
            if stale and m.value != 0.0:  # 0 V is always safe to apply, however late
                st["rejected_late"] += 1  # computed from an older measurement than the last one served
                return
            st["writes"] += 1
            self.last_received = m.value
            self.voltage = max(-self.v_max, min(self.v_max, m.value))
            self.last_write = now
            if not self.running:  # the session's first WRITE: plant time goes on from where it stopped
                self.running, self.t_start = True, now - self.t_plant
                self.next_step = now + self.step
        elif m.type == P.Msg.DISABLE:
            st["disables"] += 1
            self.advance(now)
            self.voltage_at_disable = self.voltage
            self.voltage, self.enabled = 0.0, False
            self.running = False  # frozen until the next session's first WRITE
            self._reply(m.seq, addr)

    # ---------------------------------------------------------------- loop
    def request_stop(self, *_args) -> None:
        self._stop = True

    def status(self) -> dict:
        return {"listen": f"udp://{self.host}:{self.port}", "enabled": self.enabled, "running": self.running,
                "plant_time": self.t_plant, "voltage_applied": self.voltage,
                "session_source": None if self.peer is None else _where(self.peer),
                "last_received_voltage": self.last_received, "voltage_at_disable": self.voltage_at_disable,
                "watchdog_expired": self.watchdog_expired,
                "counts": list(self.counts), **self.stats}

    def write_status(self) -> None:
        """Write the status file; a failure is counted and reported, never fatal (the rig keeps serving)."""
        if self.status_path is None:
            return
        tmp = self.status_path.with_suffix(self.status_path.suffix + ".tmp")
        try:
            tmp.write_text(json.dumps(self.status(), indent=1))
            os.replace(tmp, self.status_path)
        except OSError as e:
            self.stats["status_write_failures"] += 1
            if self.log and self.stats["status_write_failures"] == 1:
                print(f"cosim emulate: note: cannot write the status file {self.status_path}: {e.strerror}",
                      file=self.log, flush=True)

    def serve(self, duration: float | None = None) -> None:
        with self._serving:
            self._serve(duration)

    def _serve(self, duration: float | None) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.sock, selectors.EVENT_READ)
        sock = self.sock
        t_end = None if duration is None else time.perf_counter() + duration
        next_status = time.perf_counter() + 0.5
        try:
            while not self._stop:
                now = time.perf_counter()
                if t_end is not None and now >= t_end:
                    break
                armed = self.running and self.enabled and not self.watchdog_expired
                if armed and now - self.last_write > self.watchdog:
                    self.advance(now)  # held voltage until the watchdog time, then 0 V
                if self.running and now >= self.next_step:  # no datagram for a step: advance anyway
                    if now - self.next_step > 1e-3:
                        self.stats["step_late"] += 1
                    self.advance(now)
                    continue
                if now >= next_status:
                    self.write_status()
                    next_status = now + 0.5
                wait = 0.05
                if self.running:
                    wait = min(wait, self.next_step - now)
                if self.running and self.enabled and not self.watchdog_expired:
                    wait = min(wait, self.last_write + self.watchdog - now + 1e-4)
                if sel.select(max(0.0, wait)):
                    while True:
                        try:
                            data, addr = sock.recvfrom(512)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            break
                        self.handle(data, addr, time.perf_counter())
        finally:
            sel.close()

    def close(self) -> None:
        """Stop serving (waiting for a serve() on another thread to return, so the plant is never
        freed under a step), write the status, free the socket and the plant."""
        self._stop = True
        with self._serving:
            try:
                self.write_status()
            finally:
                self.sock.close()
                self.comp.close()
