"""Sessions bound to a source address: the emulator refuses a session's datagrams from any other
source (every message type, real sockets; and a real `cosim emulate` process), and the UDP backend
takes replies only from the address it sent to."""

from __future__ import annotations

import json
import socket
import threading

import pytest
from support import EmulatorProcess, EmulatorSocket, FakeRig, Peer, wait_until

from cosim.bridge import protocol as P
from cosim.bridge.backends import BackendWrongSource, EncoderMap, UDPBackend
from cosim.bridge.emulator import Emulator

HIGH_SEQ = 0xFFFFFF00  # an intruder's try at locking the owner out ("out of order")
WAIT = 120.0  # s: generous, for a loaded machine; a pass never waits for it


@pytest.fixture
def emulator(plant_fmu):
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05, max_age=1.0)
    th = threading.Thread(target=emu.serve, daemon=True)
    th.start()
    yield emu
    emu.request_stop()
    th.join(WAIT)
    emu.close()


def _open(peer: Peer, watchdog: float = 1.0) -> P.Message:
    seq = peer.send(P.Msg.ENABLE, value=watchdog)
    st = peer.recv()
    assert st is not None and st.ack == seq and st.flags & P.Flag.ENABLED, st
    return st


def _refusal(st: P.Message | None, session: int, ack: int, flag: P.Flag) -> None:
    """A refusal: only its flag, no counts, no voltage."""
    assert st is not None
    assert (st.type, st.session, st.ack, st.flags, st.counts0, st.counts1, st.value) == \
        (P.Msg.STATE, session, ack, int(flag), 0, 0, 0.0)


# ENABLE/WRITE from another address (127.0.0.2), the others from another port of the owner's address
SECOND_SOURCES = [(P.Msg.ENABLE, "127.0.0.2"), (P.Msg.READ, "127.0.0.1"), (P.Msg.WRITE, "127.0.0.2"),
                  (P.Msg.DISABLE, "127.0.0.1"), (P.Msg.STATE, "127.0.0.2")]


@pytest.mark.parametrize("type_, host", SECOND_SOURCES, ids=[t.name for t, _ in SECOND_SOURCES])
def test_a_second_source_is_refused_for_every_message_type(emulator, type_, host):
    """The intruder knows the live session id, the READ the owner's WRITE answers and sends a seq
    far ahead: it is refused (WRONG_SOURCE, nothing of the rig's state), counted, and the owner
    keeps its voltage, its sequence numbers and its session."""
    emu = emulator
    owner = Peer(emu.port)
    intruder = Peer(emu.port, host, session=owner.session)
    try:
        _open(owner)
        r1 = owner.send(P.Msg.READ)
        st1 = owner.recv()
        assert st1.ack == r1
        owner.send(P.Msg.WRITE, ack=r1, value=2.0)
        wait_until(lambda: emu.stats["writes"] == 1, "the owner's WRITE")
        value = 0.05 if type_ == P.Msg.ENABLE else 7.5  # ENABLE: a watchdog request
        intruder.send(type_, seq=HIGH_SEQ, ack=r1, value=value, counts0=1, counts1=2)
        if type_ != P.Msg.STATE:
            _refusal(intruder.recv(), owner.session, HIGH_SEQ, P.Flag.WRONG_SOURCE)
        wait_until(lambda: emu.stats["rejected_wrong_source"] == 1, "the refusal to be counted")
        # the owner is not locked out, and the rig holds the owner's voltage
        r2 = owner.send(P.Msg.READ)
        st2 = owner.recv()
        assert st2.ack == r2 and st2.seq == st1.seq + 1 and st2.flags & P.Flag.ENABLED
        assert st2.value == (0.0 if st2.flags & P.Flag.WATCHDOG else 2.0)  # 0 V only after a 1 s stall
        assert abs(st2.counts1 - EncoderMap().counts(0.0, 0.05)[1]) < 100  # the rig's counts, near upright
        owner.send(P.Msg.WRITE, ack=r2, value=1.0)
        wait_until(lambda: emu.stats["writes"] == 2, "the owner's second WRITE")
        assert emu.last_received == 1.0
        s = emu.stats
        assert s["rejected_out_of_order"] == s["rejected_duplicate"] == s["rejected_late"] == 0
        assert (s["enables"], s["reads"], s["disables"], s["rejected_wrong_source"]) == (1, 2, 0, 1)
        assert emu.session == owner.session and emu.peer == owner.source and emu.enabled
        assert emu.watchdog == 1.0 and emu.seq_filter.last == owner.seq
        assert intruder.recv(0) is None  # one refusal at most, nothing for a STATE
    finally:
        owner.close()
        intruder.close()


def test_the_binding_lasts_as_long_as_the_session(emulator):
    """A second source's ENABLE of a new session while one is live is refused (BUSY); after the
    owner's DISABLE its session id stays bound to it; the next session binds to its own source."""
    emu = emulator
    owner, other = Peer(emu.port), Peer(emu.port, "127.0.0.2")
    try:
        _open(owner)
        e = other.send(P.Msg.ENABLE, value=0.05)
        _refusal(other.recv(), other.session, e, P.Flag.BUSY)
        d = owner.send(P.Msg.DISABLE)
        st = owner.recv()
        assert st.ack == d and not st.flags & P.Flag.ENABLED
        r = other.send(P.Msg.READ, session=owner.session)  # the ended session, from elsewhere
        _refusal(other.recv(), owner.session, r, P.Flag.WRONG_SOURCE)
        _open(other)  # a new session, bound to the other source
        assert emu.session == other.session and emu.peer == other.source
        r = owner.send(P.Msg.READ, session=other.session)
        _refusal(owner.recv(), other.session, r, P.Flag.WRONG_SOURCE)
        assert emu.stats["refused_busy"] == 1 and emu.stats["rejected_wrong_source"] == 2
    finally:
        owner.close()
        other.close()


def test_a_second_source_feeds_neither_the_watchdog_nor_the_session_timeout(plant_fmu):
    """Driven through ``handle`` with explicit arrival times: an intruder sending the session's
    READs and WRITEs every 10 ms keeps neither the watchdog nor the session alive."""
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05, session_timeout=1.0)
    emu.sock = EmulatorSocket(emu.sock)
    owner, intruder, third = ("127.0.0.1", 50000), ("127.0.0.1", 50001), ("127.0.0.3", 50000)
    s = 0x5E55
    try:
        emu.handle(P.pack(P.Msg.ENABLE, s, 1, value=0.05), owner, 10.0)
        emu.handle(P.pack(P.Msg.READ, s, 2), owner, 10.001)
        emu.handle(P.pack(P.Msg.WRITE, s, 3, ack=2, value=2.0), owner, 10.002)
        for k in range(1, 160):  # 10.01 .. 11.59 s
            t = 10.002 + 0.01 * k
            emu.handle(P.pack(P.Msg.READ, s, 100 + 2 * k), intruder, t)
            emu.handle(P.pack(P.Msg.WRITE, s, 101 + 2 * k, ack=100 + 2 * k, value=2.0), intruder, t + 1e-4)
        emu.advance(11.59)  # what the serving loop does whenever it wakes
        assert emu.stats["watchdog_trips"] == 1 and emu.voltage == 0.0 and emu.stats["writes"] == 1
        assert all(m.flags == P.Flag.WRONG_SOURCE and addr == intruder for m, addr in emu.sock.sent[2:])
        # the owner went silent at 10.002 s: its session lapsed at 11.002 s, whatever the intruder sent
        emu.handle(P.pack(P.Msg.ENABLE, 0x7111, 1, value=0.05), third, 11.6)
        m, addr = emu.sock.sent[-1]
        assert addr == third and m.flags & P.Flag.ENABLED and emu.session == 0x7111 and emu.peer == third
    finally:
        emu.close()


def test_a_real_emulator_refuses_a_second_source_and_keeps_serving(fmu_dir, tmp_path):
    """`cosim emulate` as a process, the UDP backend as the bridge: an intruder on another address
    sends every message type of the live session; the rig stays the backend's, at 0 V, frozen (no
    intruder WRITE ever started its plant), and says what it refused."""
    emu = EmulatorProcess(fmu_dir, ["alpha0=0.05"], tmp_path / "emu.json", extra=["--session-timeout", "60"])
    b = UDPBackend("127.0.0.1", emu.port, EncoderMap(), timeout=1.0, watchdog=1.0, connect_timeout=WAIT)
    b.timeout = WAIT  # (beyond the option's range: a loaded machine must not make this test fail)
    intruder = Peer(emu.port, "127.0.0.2")
    try:
        b.open()
        b.enable()
        bridge_source = f"127.0.0.1:{b.sock.getsockname()[1]}"
        intruder.session = b.session
        first = b.read()
        refused = 0
        for type_ in (P.Msg.READ, P.Msg.WRITE, P.Msg.ENABLE, P.Msg.DISABLE, P.Msg.STATE):
            intruder.send(type_, seq=HIGH_SEQ + int(type_), ack=b._last_read_seq, value=7.5)
            if type_ != P.Msg.STATE:
                _refusal(intruder.recv(), b.session, HIGH_SEQ + int(type_), P.Flag.WRONG_SOURCE)
                refused += 1
            assert b.read() == first  # the owner is served; the plant never started: the same angles
            assert b.rig_flags == P.Flag.ENABLED and b.rig_voltage == 0.0
        report = b.safe_stop()
        assert report.safe, report.describe()
    finally:
        b.close()
        intruder.close()
        code, out, err = emu.stop()
    assert code == 0, err
    status = json.loads((tmp_path / "emu.json").read_text())
    assert status["rejected_wrong_source"] == 5 and status["writes"] == 1 and status["last_received_voltage"] == 0.0
    assert status["rejected_out_of_order"] == 0 and status["enables"] == 1 and status["session_source"] == bridge_source
    assert "wrong_source 5" in out  # the exit summary's rejected counters
    assert f"refused a datagram of session {b.session:#010x} from 127.0.0.2:" in err
    assert refused == 4


def test_a_bridge_whose_port_changed_is_refused_and_says_so(emulator):
    """The bridge's source port changes mid-session (a NAT rebinding, here a new socket): the rig
    refuses it as a wrong source; the bridge fails on that refusal (never taking it as a reading,
    nor as a confirmed 0 V or disable), and the rig's watchdog cuts the voltage."""
    emu = emulator
    b = UDPBackend("127.0.0.1", emu.port, EncoderMap(), timeout=1.0, watchdog=0.05)
    b.timeout = WAIT
    try:
        b.open()
        b.enable()
        b.read()
        b.write(2.0)
        wait_until(lambda: emu.stats["writes"] == 1, "the bridge's WRITE")
        b.sock.close()
        b.open()  # the same session, from a new port
        with pytest.raises(BackendWrongSource, match="bound to another source address"):
            b.read()
        report = b.safe_stop()
        assert not report.zero_confirmed and not report.disabled
        assert "bound to another source address" in report.describe()
        assert b.stats()["rejected_out_of_order"] == 0  # the refusal of the stop's 0 V: late, not out of order
        wait_until(lambda: emu.stats["watchdog_trips"] == 1, "the rig's watchdog")
        assert emu.voltage == 0.0 and emu.stats["writes"] == 1 and emu.enabled  # the refused 0 V was not applied
        assert emu.stats["rejected_wrong_source"] >= 3  # the READ, and the stop's 0 V and READ at least
    finally:
        b.close()


# ---------------------------------------------------------------- the bridge's side
def test_the_backend_ignores_a_reply_from_another_address():
    """While the backend waits for its STATE, a perfect forgery (its session, the pending READ's
    ack, a seq far ahead, other counts) arrives from another socket first: it is never taken, and
    the backend keeps working (its sequence filter did not move)."""
    rig = FakeRig()
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind(("127.0.0.2", 0))
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(4096, 4096, 1), timeout=1.0)
    b.timeout = WAIT
    forged = []
    try:
        b.open()
        b.enable()
        bridge_addr = b.sock.getsockname()

        def script(m):
            if m.type == P.Msg.READ:
                fake = P.pack(P.Msg.STATE, m.session, HIGH_SEQ + m.seq, m.seq, 666, 777, 7.5, int(P.Flag.ENABLED))
                forger.sendto(fake, bridge_addr)  # before the rig's answer, while the backend waits
                forged.append(m.seq)
            return [rig.state(m, c0=1024 + m.seq, c1=2048)]

        rig.script = script
        for _ in range(3):
            b.read()
            assert b.counts == (1024 + b._last_read_seq, 2048) and b.rig_voltage == 0.0
        assert len(forged) == 3
        st = b.stats()
        assert st["rejected_out_of_order"] == st["rejected_late"] == 0
    finally:
        b.close()
        forger.close()
        rig.close()


class _ForeignFirst:
    """The backend's socket on a system whose kernel would deliver a datagram from another address
    to a connected UDP socket: each receive first hands over ``forged`` from ``addr``."""

    def __init__(self, sock, forged, addr):
        self.sock, self.forged, self.addr = sock, forged, addr

    def recvfrom(self, n):
        if self.forged:
            return self.forged.pop(0), self.addr
        return self.sock.recvfrom(n)

    def __getattr__(self, name):
        return getattr(self.sock, name)


def test_the_backend_counts_and_drops_what_its_kernel_lets_through():
    rig = FakeRig()
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(4096, 4096, 1), timeout=1.0)
    b.timeout = WAIT
    try:
        b.open()
        b.enable()
        seq = b.seq + 1  # the next READ
        fake = P.pack(P.Msg.STATE, b.session, HIGH_SEQ, seq, 666, 777, 7.5, int(P.Flag.ENABLED))
        b.sock = _ForeignFirst(b.sock, [fake, fake], ("127.0.0.2", rig.port))
        rig.script = lambda m: [rig.state(m, c0=1024, c1=2048)]
        b.read()
        assert b.counts == (1024, 2048) and b.stats()["rejected_wrong_source"] == 2
        b.read()  # still working
        assert b.counts == (1024, 2048) and b.stats()["rejected_out_of_order"] == 0
    finally:
        b.close()
        rig.close()
