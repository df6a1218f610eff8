"""The bridge's UDP protocol: encoding, and rejection of garbage, duplicate, late and out-of-order
datagrams by the emulator (raw socket against an in-process emulator) and by the UDP backend
(against a raw-socket fake rig)."""

from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time
import zlib

import pytest
from support import EmulatorSocket, FakeRig

from cosim.bridge import protocol as P
from cosim.bridge.backends import BackendError, BackendTimeout, BackendWatchdog, EncoderMap, UDPBackend
from cosim.bridge.emulator import Emulator


# ---------------------------------------------------------------- encoding
def test_roundtrip_and_layout():
    m = P.Message(P.Msg.STATE, 0xDEADBEEF, 7, 6, -123, 4567, 1.25, int(P.Flag.ENABLED | P.Flag.RUNNING))
    data = P.encode(m)
    assert len(data) == P.SIZE == 40
    assert data[:4] == b"RPND" and data[4] == 1 and data[5] == P.Msg.STATE
    assert P.decode(data) == m
    assert P.pack(P.Msg.STATE, 0xDEADBEEF, 7, 6, -123, 4567, 1.25, m.flags) == data
    (crc,) = struct.unpack("!I", data[36:])
    assert crc == zlib.crc32(data[:36])


@pytest.mark.parametrize("mutate, reason", [
    (lambda d: d[:-1], "size"),
    (lambda d: d + b"\0", "size"),
    (lambda d: b"XXXX" + d[4:36] + struct.pack("!I", zlib.crc32(b"XXXX" + d[4:36])), "magic"),
    (lambda d: d[:4] + b"\x02" + d[5:36] + struct.pack("!I", zlib.crc32(d[:4] + b"\x02" + d[5:36])), "version"),
    (lambda d: d[:5] + b"\x63" + d[6:36] + struct.pack("!I", zlib.crc32(d[:5] + b"\x63" + d[6:36])), "type"),
    (lambda d: d[:20] + bytes([d[20] ^ 1]) + d[21:], "CRC"),
])
def test_garbage_is_rejected(mutate, reason):
    good = P.pack(P.Msg.WRITE, 1, 2, value=3.0)
    with pytest.raises(P.ProtocolError) as e:
        P.decode(mutate(good))
    assert reason in str(e.value)


def test_seq_filter():
    f = P.SeqFilter()
    assert f.accept(5) and f.accept(6)
    assert not f.accept(6) and f.duplicate == 1
    assert not f.accept(4) and f.out_of_order == 1
    assert f.accept(10)


def test_encoder_map():
    e = EncoderMap(4096, 4096, 1)
    assert e.angles(1024, 0) == (pytest.approx(math.pi / 2), pytest.approx(-math.pi))  # hanging = -pi
    assert e.angles(0, 2048)[1] == pytest.approx(0.0)  # upright
    for theta, alpha in ((0.3, 0.05), (-1.0, math.pi), (0.0, -0.2)):
        c0, c1 = e.counts(theta, alpha)
        t2, a2 = e.angles(c0, c1)
        assert abs(t2 - theta) <= math.pi / 4096 and abs((a2 - alpha + math.pi) % (2 * math.pi) - math.pi) <= 1e-3
    q = EncoderMap(2048, 2048, -1)
    assert q.counts(0.0, math.pi) == (0, 0)
    assert (q.angles(*q.counts(0.0, 0.1))[1] - 0.1 + math.pi) % (2 * math.pi) - math.pi == pytest.approx(0, abs=4e-3)


# ---------------------------------------------------------------- emulator with a raw socket
class Raw:
    def __init__(self, port):
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s.connect(("127.0.0.1", port))
        self.s.settimeout(0.5)
        self.session, self.seq = int.from_bytes(os.urandom(4), "big"), 0

    def send(self, type_, seq=None, **kw):
        if seq is None:
            self.seq += 1
            seq = self.seq
        kw.setdefault("session", self.session)
        self.s.send(P.pack(type_, kw.pop("session"), seq, **kw))
        return seq

    def recv(self, timeout=120.0):  # a reply is expected: a loaded machine may take long
        self.s.settimeout(timeout)
        try:
            return P.decode(self.s.recv(100))
        except TimeoutError:
            return None


@pytest.fixture
def emulator(plant_fmu):
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05, max_age=0.01)
    th = threading.Thread(target=emu.serve, daemon=True)
    th.start()
    yield emu
    emu.request_stop()
    th.join(2)
    emu.close()


def _enable(raw, watchdog=0.3):
    seq = raw.send(P.Msg.ENABLE, value=watchdog)
    st = raw.recv()
    assert st is not None and st.type == P.Msg.STATE and st.ack == seq and st.flags & P.Flag.ENABLED
    return st


def test_emulator_rejects_and_counts(plant_fmu):
    """Driven through ``handle`` with explicit arrival times, so that a loaded machine cannot make a
    WRITE late or trip the watchdog: what is applied, rejected and counted."""
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05, max_age=0.01)
    emu.sock = EmulatorSocket(emu.sock, addresses=False)
    peer, s, t = ("127.0.0.1", 50000), 0x3E11, 10.0
    seq = iter(range(1, 1000))

    def send(type_, at, session=s, number=None, **kw):
        n = next(seq) if number is None else number
        emu.handle(P.pack(type_, session, n, **kw), peer, at)
        return n

    try:
        send(P.Msg.ENABLE, t, value=0.3)
        st0 = emu.sock.sent[-1]
        assert st0.flags & P.Flag.ENABLED
        assert st0.counts1 == EncoderMap().counts(0.0, 0.05)[1]  # pendulum counts: 0 hanging, here near upright
        # garbage: never answered, never applied
        n_sent = len(emu.sock.sent)
        bad = bytearray(P.pack(P.Msg.WRITE, s, 99, value=5.0))
        bad[30] ^= 0xFF
        for junk in (b"hello", os.urandom(40), bytes(bad)):
            emu.handle(junk, peer, t + 0.001)
        assert len(emu.sock.sent) == n_sent
        # a READ gets its STATE; a WRITE answering it is applied
        r1 = send(P.Msg.READ, t + 0.002)
        assert emu.sock.sent[-1].ack == r1
        w = send(P.Msg.WRITE, t + 0.003, ack=r1, value=1.5)
        # duplicate (same seq) and out-of-order (older seq) WRITEs are rejected
        send(P.Msg.WRITE, t + 0.004, number=w, ack=r1, value=9.0)
        send(P.Msg.WRITE, t + 0.004, number=w - 1, ack=r1, value=-9.0)
        # late: a WRITE computed from an older READ than the last one answered
        r2 = send(P.Msg.READ, t + 0.005)
        assert emu.sock.sent[-1].ack == r2
        send(P.Msg.WRITE, t + 0.006, ack=r1, value=7.0)
        # late: the right READ, but too long after it (max_age 10 ms)
        r3 = send(P.Msg.READ, t + 0.007)
        send(P.Msg.WRITE, t + 0.027, ack=r3, value=-7.0)
        # another session's datagrams
        send(P.Msg.WRITE, t + 0.028, session=s ^ 1, ack=r3, value=8.0)
        r4 = send(P.Msg.READ, t + 0.08)
        st = emu.sock.sent[-1]
        assert st.ack == r4 and st.value == 1.5  # the only voltage applied is the valid one
        c = emu.stats
        assert c["rejected_garbage"] == 3
        assert c["rejected_duplicate"] == 1 and c["rejected_out_of_order"] == 1
        assert c["rejected_late"] == 2 and c["rejected_foreign"] == 1
        assert c["writes"] == 1 and emu.last_received == 1.5
        # watchdog (0.3 s requested at ENABLE, armed by the WRITE at +3 ms): no valid WRITE for that long -> 0 V
        assert c["watchdog_trips"] == 0
        r5 = send(P.Msg.READ, t + 0.35)
        st = emu.sock.sent[-1]
        assert st.ack == r5 and st.value == 0.0 and st.flags & P.Flag.WATCHDOG and c["watchdog_trips"] == 1
        # DISABLE: 0 V, amplifier off; later WRITEs are refused
        d = send(P.Msg.DISABLE, t + 0.36)
        st = emu.sock.sent[-1]
        assert st.ack == d and not st.flags & P.Flag.ENABLED
        r6 = send(P.Msg.READ, t + 0.37)
        assert emu.sock.sent[-1].ack == r6
        send(P.Msg.WRITE, t + 0.371, ack=r6, value=3.0)
        emu.advance(t + 0.4)
        assert emu.voltage == 0.0 and c["rejected_disabled"] == 1
    finally:
        emu.close()


def test_plant_frozen_until_first_write_then_runs(emulator):
    raw = Raw(emulator.port)
    _enable(raw)
    time.sleep(0.1)
    assert emulator.t_plant == 0.0 and not emulator.running
    r = raw.send(P.Msg.READ)
    raw.recv()
    raw.send(P.Msg.WRITE, ack=r, value=0.0)
    time.sleep(0.2)
    r = raw.send(P.Msg.READ)
    st = raw.recv()
    assert st.flags & P.Flag.RUNNING and 0.15 < emulator.t_plant < 0.35
    c1 = st.counts1
    assert c1 != EncoderMap().counts(0.0, 0.05)[1]  # the pendulum falls from 0.05 rad at 0 V


# ---------------------------------------------------------------- UDP backend against a fake rig
def test_udp_backend_rejects_bad_answers():
    rig = FakeRig()
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(4096, 4096, 1), timeout=0.2)
    try:
        b.open()
        b.enable()
        last_state_seq = rig.out_seq

        def script(m):
            late = rig.state(m, ack=m.seq - 1, c0=999)  # late: answers an earlier request
            late_seq = rig.out_seq
            return [b"garbage!",  # garbage
                    late,
                    rig.state(m, session=m.session ^ 5, c0=998),  # another session
                    rig.state(m, seq=late_seq, c0=997),  # duplicate of the rig's seq
                    rig.state(m, seq=last_state_seq, c0=996),  # out of order
                    rig.state(m, c0=1024, c1=2048)]  # the good one

        rig.script = script
        theta, alpha = b.read()
        assert theta == pytest.approx(math.pi / 2) and alpha == pytest.approx(0.0)
        assert b.counts == (1024, 2048)
        st = b.stats()
        assert st == {"rejected_garbage": 1, "rejected_late": 1, "rejected_duplicate": 1,
                      "rejected_out_of_order": 1, "rejected_foreign": 1, "rejected_wrong_source": 0}
        # the WRITE carries the READ it answers
        b.write(2.5)
        time.sleep(0.05)
        w = rig.received[-1]
        assert w.type == P.Msg.WRITE and w.value == 2.5 and w.ack == rig.received[-2].seq
        # a rig that stops answering: a timeout, quickly
        rig.script = lambda m: []
        t = time.perf_counter()
        with pytest.raises(BackendTimeout):
            b.read()
        assert time.perf_counter() - t < 10.0  # a timeout, not a hang (0.05 s idle; minutes never)
    finally:
        b.close()
        rig.close()


def test_udp_backend_refused_is_an_error():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there
    b = UDPBackend("127.0.0.1", port, EncoderMap(), timeout=0.05, connect_timeout=0.3)
    b.open()
    with pytest.raises(BackendError, match="did not answer ENABLE"):
        b.enable()
    b.close()


# ---------------------------------------------------------------- sessions, watchdog, the last 0 V
def test_emulator_refuses_a_second_session_and_says_so(plant_fmu):
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, session_timeout=0.3)
    th = threading.Thread(target=emu.serve, daemon=True)
    th.start()
    try:
        owner, intruder = Raw(emu.port), Raw(emu.port)
        _enable(owner)
        r = owner.send(P.Msg.READ)
        assert owner.recv().ack == r
        owner.send(P.Msg.WRITE, ack=r, value=2.0)
        seq = intruder.send(P.Msg.ENABLE, value=0.05)
        st = intruder.recv()
        assert st.ack == seq and st.session == intruder.session
        assert st.flags & P.Flag.BUSY and not st.flags & P.Flag.ENABLED
        # the intruder cannot command the rig: its WRITE is foreign
        intruder.send(P.Msg.WRITE, ack=seq, value=-9.0)
        r = owner.send(P.Msg.READ)
        st = owner.recv()
        assert st.ack == r and st.value == 2.0 and st.flags & P.Flag.ENABLED
        assert emu.session == owner.session and emu.stats["refused_busy"] == 1
        # a session that went silent (its bridge died) lapses after the session timeout
        time.sleep(0.45)
        _enable(intruder)
        assert emu.session == intruder.session
    finally:
        emu.request_stop()
        th.join(2)
        emu.close()


@pytest.mark.parametrize("watchdog", [100.0, 1e-4, -1.0, math.inf, math.nan])
def test_emulator_bounds_the_requested_watchdog(emulator, watchdog):
    raw = Raw(emulator.port)
    seq = raw.send(P.Msg.ENABLE, value=watchdog)
    st = raw.recv()
    assert st.ack == seq and st.flags & P.Flag.BAD_REQUEST and not st.flags & P.Flag.ENABLED
    assert not emulator.enabled and emulator.stats["refused_bad_request"] == 1


def test_a_zero_command_is_always_applied(plant_fmu):
    """Driven through ``handle`` with explicit arrival times (a loaded machine cannot make a WRITE late):
    a 0 V WRITE is applied however old the READ it answers, a late non-zero one is not."""
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.3, max_age=0.01)
    emu.sock = EmulatorSocket(emu.sock, addresses=False)
    peer, s = ("127.0.0.1", 50000), 0x2E40
    try:
        emu.handle(P.pack(P.Msg.ENABLE, s, 1, value=0.3), peer, 10.0)
        assert emu.sock.sent[-1].flags & P.Flag.ENABLED
        emu.handle(P.pack(P.Msg.READ, s, 2), peer, 10.001)
        emu.handle(P.pack(P.Msg.WRITE, s, 3, ack=2, value=1.5), peer, 10.002)
        assert emu.last_received == 1.5
        emu.handle(P.pack(P.Msg.READ, s, 4), peer, 10.003)
        emu.handle(P.pack(P.Msg.WRITE, s, 5, ack=2, value=0.0), peer, 10.033)  # 31 ms after an older READ
        emu.handle(P.pack(P.Msg.READ, s, 6), peer, 10.034)
        st = emu.sock.sent[-1]
        assert st.ack == 6 and st.value == 0.0 and emu.last_received == 0.0
        emu.handle(P.pack(P.Msg.WRITE, s, 7, ack=4, value=3.0), peer, 10.035)  # late and non-zero: rejected
        emu.handle(P.pack(P.Msg.DISABLE, s, 8), peer, 10.036)
        assert emu.sock.sent[-1].ack == 8
        assert emu.voltage_at_disable == 0.0 and emu.stats["rejected_late"] == 1
    finally:
        emu.close()


def test_udp_backend_ends_on_the_watchdog_flag_and_confirms_zero():
    rig = FakeRig()
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(4096, 4096, 1), timeout=0.2)
    try:
        b.open()
        b.enable()
        applied = {"v": 4.0, "on": True}

        def script(m):
            if m.type == P.Msg.WRITE:
                applied["v"] = m.value
                return []
            if m.type == P.Msg.DISABLE:
                applied["on"] = False
            flags = int(P.Flag.RUNNING | P.Flag.WATCHDOG | (P.Flag.ENABLED if applied["on"] else 0))
            rig.out_seq += 1
            return [P.pack(P.Msg.STATE, m.session, rig.out_seq, m.seq, 1, 2, applied["v"], flags)]

        rig.script = script
        rig.out_seq += 1
        with pytest.raises(BackendWatchdog, match="watchdog expired"):
            b.read()
        rig.out_seq += 1
        report = b.safe_stop()
        assert report.zero_confirmed and report.disabled and applied["v"] == 0.0 and not applied["on"]
        assert report.describe() == "0 V confirmed by the rig, amplifier disabled"
    finally:
        b.close()
        rig.close()


def test_udp_backend_reports_an_unconfirmed_zero():
    rig = FakeRig()
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(), timeout=0.05, watchdog=0.05)
    try:
        b.open()
        b.enable()
        rig.script = lambda m: []  # the rig stops answering
        t = time.perf_counter()
        report = b.safe_stop()
        elapsed = time.perf_counter() - t
        assert not report.zero_confirmed and not report.disabled and not report.safe
        assert "NOT confirmed" in report.describe() and "watchdog sets 0 V within 50 ms" in report.describe()
        # 0 V and DISABLE were each resent for the rig's watchdog time (at least 100 ms), then given up
        writes = [m for m in rig.received if m.type == P.Msg.WRITE and m.value == 0.0]
        disables = [m for m in rig.received if m.type == P.Msg.DISABLE]
        assert len(writes) >= 3 and len(disables) >= 3 and elapsed < 10.0  # given up, not resent forever
    finally:
        rig.close()


def test_udp_backend_refused_by_a_busy_rig():
    rig = FakeRig()
    rig.script = lambda m: [P.pack(P.Msg.STATE, m.session, 7, m.seq, 0, 0, 0.0, int(P.Flag.BUSY))]
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(), timeout=0.05)
    try:
        b.open()
        with pytest.raises(BackendError, match="in use by another session"):
            b.enable()
    finally:
        b.close()
        rig.close()


@pytest.mark.parametrize("uri, message", [("udp://127.0.0.1", "no port"), ("udp://[::1]", "no port"),
                                          ("udp://host:x", "is not a number")])
def test_udp_uri_errors(uri, message):
    with pytest.raises(ValueError, match=message):
        P.parse_udp_uri(uri)


def test_stop_survives_a_lost_zero_and_a_lost_disable():
    """The first 0 V WRITE and the first DISABLE are lost: both are resent until the rig confirms."""
    rig = FakeRig()
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(), timeout=0.05)
    state = {"v": 2.0, "on": True, "lost_zero": 0, "lost_disable": 0}

    def script(m):
        if m.type == P.Msg.WRITE:
            if m.value == 0.0 and state["lost_zero"] == 0:
                state["lost_zero"] += 1  # dropped
            else:
                state["v"] = m.value
            return []
        if m.type == P.Msg.DISABLE:
            if state["lost_disable"] == 0:
                state["lost_disable"] += 1
                return []  # dropped: no answer
            state["on"], state["v"] = False, 0.0
        rig.out_seq += 1
        flags = int(P.Flag.ENABLED) if state["on"] else 0
        return [P.pack(P.Msg.STATE, m.session, rig.out_seq, m.seq, 0, 0, state["v"], flags)]

    try:
        b.open()
        b.enable()
        rig.script = script
        b.read()
        b.write(2.0)
        report = b.safe_stop()
        assert report.safe and report.describe() == "0 V confirmed by the rig, amplifier disabled"
        assert state == {"v": 0.0, "on": False, "lost_zero": 1, "lost_disable": 1}
    finally:
        rig.close()


def _datagram(type_, session, seq, **kw):
    return P.pack(type_, session, seq, **kw)


@pytest.mark.parametrize("keep_state", [False, True], ids=["reset", "keep-state"])
def test_emulator_sessions_are_single_use_and_start_frozen(plant_fmu, keep_state):
    """Driven through ``handle`` with explicit arrival times: a replayed old session is refused; a new
    session's plant waits for its first WRITE, and its watchdog is not armed before it; it starts from
    the plant's initial state (reset), or with ``keep_state`` where the last session left it."""
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05, session_timeout=1.0,
                   keep_state=keep_state)
    emu.sock = EmulatorSocket(emu.sock, addresses=False)
    sent = emu.sock.sent
    try:
        a, b, addr = 0xA, 0xB, ("127.0.0.1", 9)
        initial = emu.counts
        emu.handle(_datagram(P.Msg.ENABLE, a, 1, value=0.05), addr, 10.0)
        emu.handle(_datagram(P.Msg.READ, a, 2), addr, 10.001)
        emu.handle(_datagram(P.Msg.WRITE, a, 3, ack=2, value=1.0), addr, 10.002)
        emu.handle(_datagram(P.Msg.READ, a, 4), addr, 10.1)
        emu.handle(_datagram(P.Msg.DISABLE, a, 5), addr, 10.101)
        t_a, counts_a = emu.t_plant, emu.counts
        assert 0.09 < t_a < 0.11 and emu.stats["watchdog_trips"] == 1  # the plant ran under session a
        assert counts_a != initial  # 1 V for 50 ms moved the arm
        # session b: frozen, watchdog not armed, until its first WRITE
        emu.handle(_datagram(P.Msg.ENABLE, b, 1, value=0.05), addr, 11.0)
        emu.handle(_datagram(P.Msg.READ, b, 2), addr, 11.2)
        st = sent[-1]
        t_b = t_a if keep_state else 0.0
        assert st.ack == 2 and not st.flags & (P.Flag.WATCHDOG | P.Flag.RUNNING) and emu.t_plant == t_b
        assert (st.counts0, st.counts1) == (counts_a if keep_state else initial)
        assert emu.stats["plant_resets"] == (0 if keep_state else 1)
        emu.handle(_datagram(P.Msg.WRITE, b, 3, ack=2, value=0.0), addr, 11.201)
        emu.handle(_datagram(P.Msg.READ, b, 4), addr, 11.221)
        assert sent[-1].flags & P.Flag.RUNNING and emu.t_plant == pytest.approx(t_b + 0.02, abs=1e-6)
        emu.handle(_datagram(P.Msg.DISABLE, b, 5), addr, 11.222)
        # a replay of session a's capture: refused, and the refusal says nothing of the rig
        emu.handle(_datagram(P.Msg.ENABLE, a, 1, value=0.05), addr, 12.0)
        st = sent[-1]
        assert st.flags == P.Flag.USED_SESSION and st.counts0 == st.counts1 == 0 and st.value == 0.0
        assert not emu.enabled and emu.stats["refused_used_session"] == 1
    finally:
        emu.close()


def test_emulator_watchdog_trip_is_latched_until_a_new_session(plant_fmu):
    """Driven through ``handle`` with explicit arrival times: 3 V, no WRITE for 100 ms (watchdog 50 ms):
    0 V, flag 2; then a fresh 5 V WRITE, a resent ENABLE and a 0 V WRITE change nothing: 0 V stays
    applied, flag 2 set.  After DISABLE, a new session's ENABLE gives a rig that applies 5 V again."""
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05, max_age=0.01)
    emu.sock = EmulatorSocket(emu.sock, addresses=False)
    sent, addr, a, b = emu.sock.sent, ("127.0.0.1", 9), 0xA1, 0xB2
    try:
        emu.handle(_datagram(P.Msg.ENABLE, a, 1, value=0.05), addr, 10.0)
        emu.handle(_datagram(P.Msg.READ, a, 2), addr, 10.001)
        emu.handle(_datagram(P.Msg.WRITE, a, 3, ack=2, value=3.0), addr, 10.002)
        emu.handle(_datagram(P.Msg.READ, a, 4), addr, 10.102)
        st = sent[-1]
        assert st.ack == 4 and st.value == 0.0 and st.flags & P.Flag.WATCHDOG and emu.stats["watchdog_trips"] == 1
        emu.handle(_datagram(P.Msg.WRITE, a, 5, ack=4, value=5.0), addr, 10.103)  # fresh, answers READ 4
        st = sent[-1]  # refused, and told so
        assert st.ack == 5 and st.value == 0.0 and st.flags & P.Flag.WATCHDOG and st.flags & P.Flag.ENABLED
        emu.handle(_datagram(P.Msg.ENABLE, a, 6, value=0.05), addr, 10.104)  # a resent ENABLE clears nothing
        assert sent[-1].ack == 6 and sent[-1].flags & P.Flag.WATCHDOG
        emu.handle(_datagram(P.Msg.READ, a, 7), addr, 10.105)
        emu.handle(_datagram(P.Msg.WRITE, a, 8, ack=7, value=5.0), addr, 10.106)
        n_sent = len(sent)
        emu.handle(_datagram(P.Msg.WRITE, a, 9, ack=7, value=0.0), addr, 10.107)
        assert len(sent) == n_sent  # a 0 V WRITE: nothing to tell
        emu.handle(_datagram(P.Msg.READ, a, 10), addr, 10.2)
        st = sent[-1]
        assert st.ack == 10 and st.value == 0.0 and st.flags & P.Flag.WATCHDOG
        assert emu.voltage == 0.0 and float(emu._vin.values[0]) == 0.0 and emu.last_received == 3.0
        assert emu.stats["rejected_expired"] == 3 and emu.stats["writes"] == 1 and emu.stats["watchdog_trips"] == 1
        emu.handle(_datagram(P.Msg.DISABLE, a, 11), addr, 10.201)
        assert not sent[-1].flags & P.Flag.ENABLED
        # a new session: WRITEs are applied again
        emu.handle(_datagram(P.Msg.ENABLE, b, 1, value=0.05), addr, 11.0)
        assert sent[-1].flags & P.Flag.ENABLED and not sent[-1].flags & P.Flag.WATCHDOG
        emu.handle(_datagram(P.Msg.READ, b, 2), addr, 11.001)
        emu.handle(_datagram(P.Msg.WRITE, b, 3, ack=2, value=5.0), addr, 11.002)
        emu.handle(_datagram(P.Msg.READ, b, 4), addr, 11.012)
        st = sent[-1]
        assert st.ack == 4 and st.value == 5.0 and not st.flags & P.Flag.WATCHDOG and emu.voltage == 5.0
        assert emu.stats["writes"] == 2 and emu.stats["rejected_expired"] == 3
    finally:
        emu.close()


def test_emulator_stall_is_cut_at_the_watchdog_time(plant_fmu):
    """The emulator itself stalls 0.5 s with 2 V held: the plant gets 2 V only until the watchdog time."""
    ref = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05)
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05)
    try:
        for e in (ref, emu):
            e.sock = EmulatorSocket(e.sock, addresses=False)
            addr = ("127.0.0.1", 9)
            e.handle(_datagram(P.Msg.ENABLE, 7, 1, value=0.05), addr, 0.0)
            e.handle(_datagram(P.Msg.READ, 7, 2), addr, 0.0)
            e.handle(_datagram(P.Msg.WRITE, 7, 3, ack=2, value=2.0), addr, 0.0)
        ref.advance(0.05)  # 2 V for exactly the watchdog time
        ref.voltage = 0.0
        ref._integrate(0.5)
        emu.handle(_datagram(P.Msg.READ, 7, 4), addr, 0.5)  # the first datagram after the stall
        assert emu.stats["watchdog_trips"] == 1 and emu.voltage == 0.0
        assert emu._out.get().tolist() == ref._out.get().tolist()
    finally:
        ref.close()
        emu.close()
