"""The UDP backend: a custom rig (or ``cosim emulate``) behind the datagram protocol of
:mod:`cosim.bridge.protocol`."""

from __future__ import annotations

import os
import socket
import time

from ...errors import UserError
from .. import bounds
from .. import protocol as P
from .common import (
    Backend,
    BackendError,
    BackendRefusal,
    BackendRefused,
    BackendTimeout,
    BackendWatchdog,
    BackendWrongSource,
    EncoderMap,
    StopReport,
)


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
        self.n_garbage = self.n_stale = self.n_foreign = self.n_wrong_source = self.n_timeouts = 0
        self.peer: tuple | None = None  # the rig's source address (P.source): the only one answers come from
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
            self.peer = P.source(s.getpeername())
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
                data, addr = s.recvfrom(256)
            except TimeoutError:
                continue
            except ConnectionRefusedError:
                self.failed = True
                raise BackendRefused(f"{self.uri}: the rig stopped answering (connection refused: "
                                   "nothing listens on that port any more)") from None
            except OSError as e:
                raise BackendError(f"{self.uri}: receive failed: {e.strerror or e}") from None
            if P.source(addr) != self.peer:  # the kernel drops these on a connected socket; in case it does not
                self.n_wrong_source += 1
                continue
            try:
                m = P.decode(data)
            except P.ProtocolError:
                self.n_garbage += 1
                continue
            if m.type != P.Msg.STATE or m.session != self.session:
                self.n_foreign += 1
                continue
            if m.flags & P.REFUSALS:  # nothing of the rig's state: never a reading nor a confirmation
                if m.ack != ack:  # (refusals have their own seq numbers: the ack alone tells)
                    self.n_stale += 1
                    continue
                self.failed = True
                raise self._refusal(m.flags)
            if not self._peer_seq.accept(m.seq):
                continue
            if m.ack != ack:
                self.n_stale += 1  # the answer to an earlier request, arriving late
                continue
            self.rig_flags, self.rig_voltage = m.flags, m.value
            return m

    def _refusal(self, flags: int) -> BackendRefusal:
        if flags & P.Flag.WRONG_SOURCE:
            return BackendWrongSource(f"{self.uri}: the rig refused this bridge's datagrams: its session is bound "
                                      "to another source address (did this host's address or port change?)")
        if flags & P.Flag.BUSY:
            return BackendRefusal(f"{self.uri}: the rig is in use by another session (it refused ENABLE); "
                                  "stop that bridge first")
        if flags & P.Flag.BAD_REQUEST:
            return BackendRefusal(f"{self.uri}: the rig refused the watchdog timeout of {self.watchdog:g} s")
        return BackendRefusal(f"{self.uri}: the rig refused session id {self.session} (used before)")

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
            except BackendRefusal:
                raise
            except BackendError as e:  # connection refused: maybe not up yet
                last = e
                time.sleep(0.05)
                continue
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
            except BackendRefusal as e:
                problems.append(f"{what}: {e}")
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
                "rejected_foreign": self.n_foreign, "rejected_wrong_source": self.n_wrong_source}
