"""Hardware backends of the bridge: one small interface, a UDP backend and a Quanser HIL backend.

A backend is opened, enabled (amplifier on, rig watchdog started), then each sample ``read()``
returns the two angles (rad: arm ``theta``, pendulum ``alpha`` with 0 upright) and ``write(V)``
sets the motor voltage.  ``disable()`` writes 0 V and turns the amplifier off; ``close()``
releases the hardware.  ``safe_stop()`` does both and never raises: it runs on every exit path.

URIs: ``udp://HOST:PORT`` (see :mod:`cosim.bridge.protocol`) and
``quanser:BOARD:ID[?key=value&...]`` (e.g. ``quanser:q8_usb:0``, ``quanser:qube_servo2_usb:0``).
"""

from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass
from urllib.parse import parse_qsl

import numpy as np

from ..errors import UserError
from . import bounds
from . import protocol as P

TWO_PI = 2.0 * math.pi


class BackendError(RuntimeError):
    """The rig failed (no answer, watchdog expired, I/O error); the message says why in one line."""


class BackendTimeout(BackendError):
    pass


class BackendRefused(BackendError):
    """Nothing listens at the rig's address any more (the kernel says connection refused)."""


class BackendWatchdog(BackendError):
    """The rig's watchdog expired: it cut the voltage because no valid command arrived in time."""


@dataclass
class StopReport:
    """What :meth:`Backend.safe_stop` achieved.  ``zero_confirmed``: the rig itself reported 0 V
    applied (UDP: the voltage in its reply) or the call that sets the output succeeded (HIL);
    ``disabled``: the amplifier off, confirmed the same way; ``enabled``: the rig had been enabled
    at all (a bridge that never got the rig has nothing to stop)."""

    zero_confirmed: bool
    problems: list[str]
    watchdog: float = 0.0  # s, the rig-side watchdog that sets 0 V if nothing else did
    disabled: bool = False
    enabled: bool = True

    @property
    def safe(self) -> bool:
        return not self.enabled or (self.zero_confirmed and self.disabled)

    def describe(self) -> str:
        if not self.enabled:
            return "the rig was never enabled"
        if self.zero_confirmed:
            zero = "0 V confirmed by the rig"
        else:
            why = "; ".join(self.problems) or "no confirmation"
            wd = f"; the rig's watchdog sets 0 V within {self.watchdog * 1e3:.0f} ms" if self.watchdog else ""
            zero = f"0 V sent but NOT confirmed ({why}){wd}"
        return zero + (", amplifier disabled" if self.disabled else ", amplifier disable NOT confirmed")


@dataclass(frozen=True)
class EncoderMap:
    """Counts <-> angles.  Arm: ``theta = theta_sign * counts0 * 2 pi / N0``.  Pendulum (reads 0
    hanging down): ``alpha = alpha_sign * counts1 * 2 pi / N1 - pi`` (0 upright, modulo 2 pi)."""

    counts_theta: int = 4096
    counts_alpha: int = 4096
    alpha_sign: int = 1
    theta_sign: int = 1

    def angles(self, c0: int, c1: int) -> tuple[float, float]:
        return (self.theta_sign * c0 * TWO_PI / self.counts_theta,
                self.alpha_sign * c1 * TWO_PI / self.counts_alpha - math.pi)

    def counts(self, theta: float, alpha: float) -> tuple[int, int]:
        """The inverse (used by the emulator): ``alpha`` as in Eq. 1 (pi = hanging)."""
        c0 = round(self.theta_sign * theta * self.counts_theta / TWO_PI)
        c1 = round(self.alpha_sign * (alpha - math.pi) * self.counts_alpha / TWO_PI)
        return int(c0), int(c1)

    @classmethod
    def from_rig(cls, rig) -> EncoderMap:
        return cls(int(rig.encoder_theta) or 4096, int(rig.encoder_alpha) or 4096, int(rig.alpha_sign))


class Backend:
    """The interface.  ``counts`` holds the raw encoder counts of the last read."""

    uri: str = ""
    has_watchdog: bool = False
    watchdog: float = 0.0
    counts: tuple[int, int] = (0, 0)
    ever_enabled: bool = False  # set by enable(): whether stopping has anything to stop

    def open(self) -> None:
        raise NotImplementedError

    def enable(self, should_stop=None) -> None:
        raise NotImplementedError

    def read(self) -> tuple[float, float]:
        raise NotImplementedError

    def write(self, volts: float) -> None:
        raise NotImplementedError

    def disable(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def stats(self) -> dict:
        return {}

    def safe_stop(self) -> StopReport:
        """0 V and amplifier off, each confirmed where the rig can say so, then close; never raises."""
        problems: list[str] = []
        was_enabled = self.ever_enabled
        zero = disabled = False
        try:
            self.write(0.0)
            zero = True
        except Exception as e:  # noqa: BLE001 - every exit path must get through this
            problems.append(f"write 0 V: {e}")
        try:
            self.disable()
            disabled = True
        except Exception as e:  # noqa: BLE001
            problems.append(f"disable: {e}")
        try:
            self.close()
        except Exception as e:  # noqa: BLE001
            problems.append(f"close: {e}")
        return StopReport(zero, problems, self.watchdog if self.has_watchdog else 0.0, disabled, was_enabled)


# ---------------------------------------------------------------- UDP
class UDPBackend(Backend):
    """A custom rig (or ``cosim emulate``) behind the datagram protocol of :mod:`.protocol`.

    ``timeout``: seconds to wait for a STATE after a READ (else :class:`BackendTimeout`).
    ``watchdog``: the rig-side watchdog timeout requested at ENABLE (s).
    """

    has_watchdog = True

    def __init__(self, host: str, port: int, encoder: EncoderMap, timeout: float = 0.02, watchdog: float = 0.05,
                 connect_timeout: float = 2.0):
        self.host, self.port, self.enc = host, int(port), encoder
        self.timeout = bounds.check("--timeout", timeout)
        self.watchdog = bounds.check("--watchdog", watchdog)
        self.connect_timeout = float(connect_timeout)
        self.uri = f"udp://{host}:{port}"
        self.sock: socket.socket | None = None
        self.session = int.from_bytes(os.urandom(4), "big") or 1
        self.seq = 0
        self.enabled = False
        self.failed = False
        self.counts = (0, 0)
        self.rig_flags = 0
        self.rig_voltage = 0.0
        self.n_garbage = self.n_stale = self.n_foreign = self.n_timeouts = 0
        self._peer_seq = P.SeqFilter()
        self._last_read_seq = 0

    def open(self) -> None:
        try:
            infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise UserError(f"{self.uri}: cannot resolve {self.host!r}: {e.strerror}") from None
        family, _t, _p, _c, addr = infos[0]
        s = socket.socket(family, socket.SOCK_DGRAM)
        try:
            s.connect(addr)  # a connected UDP socket only receives from the rig, and sees ICMP errors
        except OSError as e:
            s.close()
            raise BackendError(f"{self.uri}: cannot connect: {e.strerror}") from None
        self.sock = s

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return self.seq

    def _send(self, data: bytes) -> None:
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            raise BackendRefused(f"{self.uri}: the rig is not listening (connection refused)") from None
        except OSError as e:
            raise BackendError(f"{self.uri}: send failed: {e.strerror or e}") from None

    def _await_state(self, ack: int, timeout: float) -> P.Message:
        """The STATE answering request ``ack``; rejects (and counts) everything else."""
        s = self.sock
        deadline = time.perf_counter() + timeout
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                self.n_timeouts += 1
                self.failed = True
                raise BackendTimeout(f"{self.uri}: no answer from the rig within {timeout * 1e3:.0f} ms")
            s.settimeout(remaining)
            try:
                data = s.recv(256)
            except TimeoutError:
                continue
            except ConnectionRefusedError:
                self.failed = True
                raise BackendRefused(f"{self.uri}: the rig stopped answering (connection refused: "
                                   "nothing listens on that port any more)") from None
            except OSError as e:
                raise BackendError(f"{self.uri}: receive failed: {e.strerror or e}") from None
            try:
                m = P.decode(data)
            except P.ProtocolError:
                self.n_garbage += 1
                continue
            if m.type != P.Msg.STATE or m.session != self.session:
                self.n_foreign += 1
                continue
            if not self._peer_seq.accept(m.seq):
                continue
            if m.ack != ack:
                self.n_stale += 1  # the answer to an earlier request, arriving late
                continue
            self.rig_flags, self.rig_voltage = m.flags, m.value
            return m

    def enable(self, should_stop=None) -> None:
        """ENABLE until the rig answers (up to ``connect_timeout``); ``should_stop()`` is polled
        between tries so a stop request does not wait for the rig."""
        last = None
        t_end = time.perf_counter() + self.connect_timeout
        while time.perf_counter() < t_end:
            if should_stop is not None and should_stop():
                raise BackendError(f"{self.uri}: stop requested while connecting")
            seq = self._next_seq()
            self._send(P.pack(P.Msg.ENABLE, self.session, seq, value=self.watchdog))
            try:
                m = self._await_state(seq, min(0.2, max(1e-3, t_end - time.perf_counter())))
            except BackendTimeout as e:
                last = e
                continue
            except BackendError as e:  # refused: maybe not up yet
                last = e
                time.sleep(0.05)
                continue
            if m.flags & P.Flag.BUSY:
                raise BackendError(f"{self.uri}: the rig is in use by another session (it refused ENABLE); "
                                   "stop that bridge first")
            if m.flags & P.Flag.BAD_REQUEST:
                raise BackendError(f"{self.uri}: the rig refused the watchdog timeout of {self.watchdog:g} s")
            if m.flags & P.Flag.USED_SESSION:
                raise BackendError(f"{self.uri}: the rig refused session id {self.session} (used before)")
            self.n_timeouts = 0
            self.failed = False
            self.enabled = self.ever_enabled = True
            self.counts = (m.counts0, m.counts1)
            return
        raise BackendError(f"{self.uri}: the rig did not answer ENABLE within {self.connect_timeout:g} s"
                           + (f" ({last})" if last else ""))

    def read(self) -> tuple[float, float]:
        seq = self._next_seq()
        self._send(P.pack(P.Msg.READ, self.session, seq))
        m = self._await_state(seq, self.timeout)
        if m.flags & P.Flag.WATCHDOG:
            self.failed = True
            raise BackendWatchdog(f"{self.uri}: the rig's watchdog expired (no valid command for "
                                  f"{self.watchdog * 1e3:.0f} ms); the rig is at 0 V")
        if not m.flags & P.Flag.ENABLED:
            self.failed = True
            raise BackendError(f"{self.uri}: the rig no longer holds this session (amplifier not enabled)")
        self._last_read_seq = seq
        c0, c1 = m.counts0, m.counts1
        self.counts = (c0, c1)
        return self.enc.angles(c0, c1)

    def safe_stop(self) -> StopReport:
        """0 V, resent until the rig's reply shows 0 V applied, then DISABLE, resent until the rig's
        reply shows the amplifier off; each for up to the rig's watchdog time (at least 100 ms):
        one lost datagram must not leave the rig powered.  Then close.  Never raises."""
        problems: list[str] = []
        if not self.ever_enabled or self.sock is None:
            self.close()
            return StopReport(False, problems, self.watchdog, False, self.ever_enabled)
        budget = max(self.watchdog, 0.1)
        wait = min(self.timeout, 0.02)
        zero = self._until(budget, lambda: self._send(P.pack(P.Msg.WRITE, self.session, self._next_seq(),
                                                             ack=self._last_read_seq, value=0.0)),
                           P.Msg.READ, wait, lambda m: m.value == 0.0, problems, "0 V")
        self.enabled = False
        disabled = self._until(budget, None, P.Msg.DISABLE, wait, lambda m: not m.flags & P.Flag.ENABLED,
                               problems, "DISABLE")
        self.close()
        return StopReport(zero, problems, self.watchdog, disabled, True)

    def _until(self, budget: float, send_first, request: P.Msg, wait: float, confirmed, problems, what) -> bool:
        t_end = time.perf_counter() + budget
        tries = 0
        while True:
            tries += 1
            try:
                if send_first is not None:
                    send_first()
                seq = self._next_seq()
                self._send(P.pack(request, self.session, seq))
                if confirmed(self._await_state(seq, wait)):
                    return True
            except BackendRefused as e:
                problems.append(f"{what}: the rig is gone ({e})")
                return False
            except BackendError:
                pass  # no answer in time: send again
            if time.perf_counter() >= t_end:
                problems.append(f"{what}: no confirmation from the rig after {tries} tries in {budget * 1e3:.0f} ms")
                return False

    def write(self, volts: float) -> None:
        if self.sock is None:
            return
        self._send(P.pack(P.Msg.WRITE, self.session, self._next_seq(), ack=self._last_read_seq, value=float(volts)))

    def disable(self) -> None:
        if self.sock is None or not self.enabled:
            return
        self.enabled = False
        seq = self._next_seq()
        self._send(P.pack(P.Msg.DISABLE, self.session, seq))
        if not self.failed:
            try:  # the answer confirms it
                self._await_state(seq, min(self.timeout, 0.02))
            except BackendError:
                pass

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def stats(self) -> dict:
        return {"rejected_garbage": self.n_garbage, "rejected_late": self.n_stale,
                "rejected_duplicate": self._peer_seq.duplicate, "rejected_out_of_order": self._peer_seq.out_of_order,
                "rejected_foreign": self.n_foreign}


# ---------------------------------------------------------------- Quanser HIL
QUANSER_HELP = ("the Quanser HIL Python API (module quanser.hardware) is not installed. It is not on the public "
                "package index: install the Quanser SDK (or QUARC) from Quanser, then its Python wheels "
                "(quanser_api), e.g. `pip install --find-links <SDK>/python quanser-api`")

# board type -> channel map and rig preset (analog out 0 = motor voltage, encoder 0 = arm, 1 = pendulum)
QUANSER_BOARDS = {
    "q8_usb": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": None, "rig": "srv02-rotpen"},
    "q2_usb": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": None, "rig": "srv02-rotpen"},
    "qpid_e": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": None, "rig": "srv02-rotpen"},
    # QUBE-Servo 2: built-in amplifier, enabled by digital output 0
    "qube_servo2_usb": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": 0, "rig": "qube-servo2"},
    "qube_servo3_usb": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": 0, "rig": "qube-servo2"},
}


MAX_CHANNEL = 255  # HIL channel numbers the bridge accepts


def import_hil():
    try:
        from quanser.hardware import HIL, DigitalState, HILError
    except ImportError:
        raise UserError(QUANSER_HELP) from None
    return HIL, HILError, DigitalState


class QuanserBackend(Backend):
    """A Quanser data-acquisition board through ``quanser.hardware.HIL`` (imported lazily).

    At ``open`` the encoder counts are reset to 0 (``reset=0`` in the URI keeps them): start with
    the arm centred and the pendulum hanging at rest.  ``enable`` sets the board's watchdog
    expiration states (analog out 0 V, the enable line low) and enables the amplifier; the first
    ``write`` starts the watchdog (``watchdog`` s) and every ``read`` reloads it first, so a loop that
    stops for longer leaves the board at 0 V on its own.  Untested on a real board.
    """

    has_watchdog = True

    def __init__(self, board: str, ident: str, encoder: EncoderMap, watchdog: float = 0.05, ao: int = 0,
                 enc_arm: int = 0, enc_pend: int = 1, enable_do: int | None = None, reset: bool = True):
        self.board, self.ident, self.enc = board, ident, encoder
        self.watchdog = bounds.check("--watchdog", watchdog)
        self.ao, self.enc_arm, self.enc_pend, self.enable_do, self.reset = ao, enc_arm, enc_pend, enable_do, reset
        self.uri = f"quanser:{board}:{ident}"
        self.card = None
        self.enabled = False
        self._wd_running = False
        self._wd_pending = False
        self.counts = (0, 0)

    @staticmethod
    def _hil_message(e) -> str:
        return e.get_error_message() if hasattr(e, "get_error_message") else str(e)

    def _hil_error(self, what: str, e) -> BackendError:
        return BackendError(f"{self.uri}: {what}: {self._hil_message(e)}")

    def open(self) -> None:
        HIL, HILError, self._DigitalState = import_hil()
        self._HILError = HILError
        self._enc_ch = np.array([self.enc_arm, self.enc_pend], dtype=np.uint32)
        self._enc_buf = np.zeros(2, dtype=np.int32)
        self._ao_ch = np.array([self.ao], dtype=np.uint32)
        self._ao_buf = np.zeros(1, dtype=np.float64)
        self._do_ch = np.array([self.enable_do if self.enable_do is not None else 0], dtype=np.uint32)
        try:
            self.card = HIL(self.board, self.ident)
            if self.reset:
                self.card.set_encoder_counts(self._enc_ch, 2, np.zeros(2, dtype=np.int32))
            self.card.write_analog(self._ao_ch, 1, self._ao_buf)
        except HILError as e:
            raise self._hil_error("open", e) from None

    def _enable_line(self, on: bool) -> None:
        if self.enable_do is not None:
            self.card.write_digital(self._do_ch, 1, np.array([1 if on else 0], dtype=np.int8))

    def enable(self, should_stop=None) -> None:
        try:
            self.card.watchdog_set_analog_expiration_state(self._ao_ch, 1, np.zeros(1, dtype=np.float64))
            if self.enable_do is not None:
                self.card.watchdog_set_digital_expiration_state(
                    self._do_ch, 1, np.array([self._DigitalState.LOW], dtype=np.int32))
            self._enable_line(True)
        except self._HILError as e:
            raise self._hil_error("enable", e) from None
        self._wd_pending = True  # started by the first write: loading the controller may take longer
        self.enabled = self.ever_enabled = True

    def _start_watchdog(self) -> None:
        self._wd_pending = False
        try:
            self.card.watchdog_start(self.watchdog)
            self._wd_running = True
        except self._HILError as e:
            raise self._hil_error("watchdog_start", e) from None

    def read(self) -> tuple[float, float]:
        card = self.card
        try:
            if self._wd_running and not card.watchdog_reload():
                raise BackendError(f"{self.uri}: the board's watchdog expired (outputs at 0 V)")
            card.read_encoder(self._enc_ch, 2, self._enc_buf)
        except self._HILError as e:
            raise self._hil_error("read", e) from None
        c0, c1 = int(self._enc_buf[0]), int(self._enc_buf[1])
        self.counts = (c0, c1)
        return self.enc.angles(c0, c1)

    def write(self, volts: float) -> None:
        if self.card is None:
            return
        if self._wd_pending:
            self._start_watchdog()
        self._ao_buf[0] = volts
        try:
            self.card.write_analog(self._ao_ch, 1, self._ao_buf)
        except self._HILError as e:
            raise self._hil_error("write", e) from None

    def disable(self) -> None:
        """0 V, the enable line low, the watchdog stopped: each attempted even if another fails."""
        if self.card is None:
            return
        errors = []
        self._ao_buf[0] = 0.0
        steps = [("write 0 V", lambda: self.card.write_analog(self._ao_ch, 1, self._ao_buf)),
                 ("enable line low", lambda: self._enable_line(False))]
        if self._wd_running:
            steps.append(("watchdog_stop", self.card.watchdog_stop))
        for what, fn in steps:
            try:
                fn()
            except self._HILError as e:
                errors.append(f"{what}: {self._hil_message(e)}")
        self._wd_running = False
        self.enabled = False
        if errors:
            raise BackendError(f"{self.uri}: disable: " + "; ".join(errors))

    def close(self) -> None:
        if self.card is not None:
            try:
                self.card.close()
            except self._HILError as e:
                raise self._hil_error("close", e) from None
            finally:
                self.card = None


# ---------------------------------------------------------------- factory
def _bool(text: str, key: str, uri: str) -> bool:
    low = text.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise UserError(f"{uri}: {key}={text!r} is not a boolean (1/0)")


def rig_preset_for(uri: str) -> str:
    """The rig preset a hardware URI implies (``qube-servo2`` for QUBE boards)."""
    if uri.startswith("quanser:"):
        parts = uri.split("?", 1)[0].split(":")
        if len(parts) >= 2 and parts[1] in QUANSER_BOARDS:
            return QUANSER_BOARDS[parts[1]]["rig"]
    return "srv02-rotpen"


def open_backend(uri: str, encoder: EncoderMap, *, timeout: float = 0.02, watchdog: float = 0.05) -> Backend:
    """A (not yet opened) backend for ``uri``."""
    if uri.startswith("udp://"):
        try:
            host, port = P.parse_udp_uri(uri)
        except ValueError as e:
            raise UserError(str(e)) from None
        if port == 0:
            raise UserError(f"{uri}: give the rig's port (udp://HOST:PORT)")
        return UDPBackend(host, port, encoder, timeout=timeout, watchdog=watchdog)
    if uri.startswith("quanser:"):
        base, _, query = uri.partition("?")
        parts = base.split(":")
        if len(parts) != 3 or not parts[1] or not parts[2]:
            raise UserError(f"{uri}: expected quanser:BOARD:ID (e.g. quanser:q8_usb:0, quanser:qube_servo2_usb:0)")
        board, ident = parts[1], parts[2]
        if board not in QUANSER_BOARDS:
            raise UserError(f"{uri}: unknown Quanser board {board!r} (known: {', '.join(QUANSER_BOARDS)}); its "
                            "channel map and rig are not known to the bridge")
        cfg = dict(QUANSER_BOARDS[board])
        cfg.pop("rig")
        reset = True
        for key, value in parse_qsl(query, keep_blank_values=True):
            if key in ("ao", "enc_arm", "enc_pend"):
                try:
                    cfg[key] = int(value)
                except ValueError:
                    raise UserError(f"{uri}: {key}={value!r} is not a channel number") from None
                if not 0 <= cfg[key] <= MAX_CHANNEL:
                    raise UserError(f"{uri}: {key}={value!r} is not a channel number (0..{MAX_CHANNEL})")
            elif key == "enable_do":
                if value.lower() in ("", "none", "-1"):
                    cfg[key] = None
                else:
                    try:
                        cfg[key] = int(value)
                        if not 0 <= cfg[key] <= MAX_CHANNEL:
                            raise ValueError
                    except ValueError:
                        raise UserError(f"{uri}: enable_do={value!r} is not a digital channel number "
                                        f"(0..{MAX_CHANNEL}, or none)") from None
            elif key == "reset":
                reset = _bool(value, key, uri)
            elif key == "watchdog":
                try:
                    watchdog = float(value)
                except ValueError:
                    raise UserError(f"{uri}: watchdog={value!r} is not a number of seconds") from None
                bounds.check(f"{uri}: watchdog", watchdog, "watchdog")
            else:
                raise UserError(f"{uri}: unknown option {key!r} (ao, enc_arm, enc_pend, enable_do, reset, watchdog)")
        return QuanserBackend(board, ident, encoder, watchdog=watchdog, reset=reset, **cfg)
    raise UserError(f"unknown hardware {uri!r}: use udp://HOST:PORT or quanser:BOARD:ID")
