"""Fuzzing every datagram of the bridge's protocol (seeded random loops, a few seconds):

* the emulator, through ``handle`` with explicit arrival times, from its session's source and from
  others: it never raises, never applies a non-finite or out-of-limit voltage, answers garbage with
  nothing and a stranger with nothing but a refusal, and a stranger changes nothing of the session;
* a real `cosim emulate` process under a storm from a stranger and from the bridge's own socket;
* the bridge's parser (``protocol.decode``): a Message or its ProtocolError, nothing else;
* the UDP backend against a rig answering with fuzz: the real reading, or its documented errors.
"""

from __future__ import annotations

import json
import math
import random
import socket
import struct
import zlib

import pytest
from support import WAIT, EmulatorProcess, EmulatorSocket, FakeRig, Peer

from cosim.bridge import protocol as P
from cosim.bridge.backends import (
    BackendError,
    BackendRefusal,
    BackendTimeout,
    BackendWatchdog,
    BackendWrongSource,
    EncoderMap,
    UDPBackend,
)
from cosim.bridge.emulator import Emulator

EXTREME = [math.nan, -math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, -0.0, 0.0, 12.0,
           12.000000000000002, -12.5, 7.5, 1e6, 2.0**63]
INT32 = [0, 1, -1, 2**31 - 1, -(2**31)]
REFUSALS = {int(P.Flag.BUSY), int(P.Flag.BAD_REQUEST), int(P.Flag.USED_SESSION), int(P.Flag.WRONG_SOURCE)}


def _with_crc(head: bytes) -> bytes:
    return head + struct.pack("!I", zlib.crc32(head))


def value(rng: random.Random) -> float:
    return rng.choice(EXTREME) if rng.random() < 0.5 else rng.uniform(-20.0, 20.0)


def valid(rng: random.Random, session: int, seqs: list[int], ack: int, types=tuple(P.Msg)) -> bytes:
    """A well-formed datagram: a random type, the given session or another, a seq from ``seqs``."""
    s = rng.choice([session, session, session ^ 1, rng.getrandbits(32)])
    a = rng.choice([ack, ack, (ack - 1) & 0xFFFFFFFF, rng.getrandbits(32)])
    c0, c1 = rng.choice(INT32), rng.choice(INT32)
    return P.pack(rng.choice(types), s, rng.choice(seqs) & 0xFFFFFFFF, a, c0, c1, value(rng), rng.getrandbits(16))


def invalid(rng: random.Random, good: bytes) -> bytes:
    """Garbage by construction: random bytes, ``good`` truncated, extended, bit-flipped, or with a
    wrong magic, version or type under a correct CRC."""
    kind = rng.randrange(6)
    if kind == 0:
        n = rng.randrange(0, 90)
        data = rng.randbytes(n)
        return data if n != P.SIZE else data[:-1]
    if kind == 1:
        return good[: rng.randrange(0, P.SIZE)]
    if kind == 2:
        return good + rng.randbytes(rng.randrange(1, 600))
    if kind == 3:
        i = rng.randrange(P.SIZE)
        return good[:i] + bytes([good[i] ^ (1 << rng.randrange(8))]) + good[i + 1:]
    head = bytearray(good[:36])
    if kind == 4:
        head[rng.randrange(4)] ^= 1 + rng.randrange(255)  # magic
    elif rng.random() < 0.5:
        head[4] = rng.choice([0, 2, 255])  # version
    else:
        head[5] = rng.choice([0, 6, 99, 255])  # type
    return _with_crc(bytes(head))


def fuzz(rng: random.Random, session: int, seqs: list[int], ack: int, types=tuple(P.Msg)) -> bytes:
    good = valid(rng, session, seqs, ack, types)
    return good if rng.random() < 0.6 else invalid(rng, good)


def is_garbage(data: bytes) -> bool:
    try:
        P.decode(data)
    except P.ProtocolError:
        return True
    return False


# ---------------------------------------------------------------- the emulator, datagram by datagram
def _session_state(emu: Emulator) -> tuple:
    return (emu.session, emu.peer, emu.enabled, emu.voltage, emu.last_received, emu.last_write, emu.last_heard,
            emu.seq_filter.last, emu.last_read_seq, emu.last_read_time, emu.watchdog, emu.watchdog_expired,
            emu.running, emu.out_seq, emu.t_plant, emu.counts)


def _voltage_held(emu: Emulator) -> None:
    """The voltage the rig holds, and the one on the plant's input: finite, within v_max."""
    for v in (emu.voltage, float(emu._vin.values[0])):
        assert math.isfinite(v) and abs(v) <= emu.v_max, v


def test_fuzz_every_emulator_datagram(plant_fmu):
    emu = Emulator(plant_fmu, "127.0.0.1", 0, parameters={"alpha0": 0.05}, watchdog=0.05, max_age=0.01,
                   v_max=10.0, session_timeout=0.5)
    emu.sock = sock = EmulatorSocket(emu.sock)
    rng = random.Random(19)
    owner = ("127.0.0.1", 40000)
    strangers = [("127.0.0.1", 40001), ("127.0.0.2", 40000), ("10.0.0.1", 5005)]
    t, session, clamped = 100.0, None, 0
    try:
        for _ in range(6000):
            t += rng.uniform(0.0, 3e-3)
            ours = emu.session is not None and emu.session == session and emu.peer == P.source(owner)
            if not (ours and emu.enabled) and rng.random() < 0.2:  # (re)open a session of the owner's
                session = rng.getrandbits(32)
                emu.handle(P.pack(P.Msg.ENABLE, session, 1, value=rng.choice([0.0, 0.05, 1.0])), owner, t)
                continue
            last = emu.seq_filter.last or 0
            if ours and emu.enabled and last < 2**31 and rng.random() < 0.4:
                # the owner's cycle: READ, then WRITE with values from the extremes
                emu.handle(P.pack(P.Msg.READ, session, last + 1), owner, t)
                v = value(rng)
                n_invalid = emu.stats["rejected_invalid"]
                emu.handle(P.pack(P.Msg.WRITE, session, last + 2, ack=last + 1, value=v), owner, t + 1e-4)
                if not math.isfinite(v):
                    assert emu.stats["rejected_invalid"] == n_invalid + 1
                elif abs(v) > emu.v_max:
                    assert emu.voltage == math.copysign(emu.v_max, v)
                    clamped += 1
                _voltage_held(emu)
                continue
            src = owner if rng.random() < 0.3 else rng.choice(strangers)
            # from the owner: no seq beyond the next few, else the owner would lock itself out
            if src == owner:
                seqs = [max(last - 1, 0), last, last + 1, last + 2]
            else:
                seqs = [last + 1, 2**32 - 1, 0, 2**31, last]
            data = fuzz(rng, emu.session or 0, seqs, emu.last_read_seq or 0)
            before, peer, n_sent = _session_state(emu), emu.peer, len(sock.sent)
            emu.handle(data, src, t)
            _voltage_held(emu)
            replies = sock.sent[n_sent:]
            assert len(replies) <= 1
            if is_garbage(data):
                assert not replies and _session_state(emu) == before
                continue
            m = P.decode(data)
            if before[0] is not None and m.session == before[0] and P.source(src) != peer:
                assert _session_state(emu) == before  # a stranger changes nothing of the session
                assert [r.flags for r, _ in replies] == ([] if m.type == P.Msg.STATE else [P.Flag.WRONG_SOURCE])
            for r, addr in replies:  # the rig's state goes to the session's source only
                if P.source(addr) != emu.peer or r.flags in REFUSALS:
                    assert r.flags in REFUSALS and r.counts0 == r.counts1 == 0 and r.value == 0.0
        s = emu.stats
        # the fuzz reached every branch
        assert s["rejected_garbage"] > 500 and s["rejected_wrong_source"] > 200 and s["rejected_foreign"] > 100
        assert s["rejected_invalid"] > 50 and clamped > 50 and s["writes"] > 500 and s["reads"] > 500
        assert s["rejected_duplicate"] > 10 and s["rejected_out_of_order"] > 10 and s["rejected_late"] > 10
        assert s["refused_bad_request"] > 0 and s["refused_busy"] > 0 and s["disables"] > 0
    finally:
        emu.close()


def test_fuzz_a_real_emulator(fmu_dir, tmp_path):
    """`cosim emulate` as a process: bursts of fuzz from a stranger and garbage from the bridge's own
    socket, each burst followed by the bridge's READ: the rig keeps serving the bridge, counts what
    it rejected exactly, and gives the stranger refusals only."""
    emu = EmulatorProcess(fmu_dir, ["alpha0=0.05"], tmp_path / "emu.json", extra=["--session-timeout", "60"])
    b = UDPBackend("127.0.0.1", emu.port, EncoderMap(), timeout=1.0, watchdog=1.0, connect_timeout=WAIT)
    b.timeout = WAIT
    stranger = Peer(emu.port, "127.0.0.2")
    rng = random.Random(7)
    expected = {"rejected_garbage": 0, "rejected_wrong_source": 0, "rejected_foreign": 0, "refused_busy": 0}
    try:
        b.open()
        b.enable()
        first = b.read()
        for _ in range(20):
            for _ in range(40):
                data = fuzz(rng, b.session, [b.seq + 1, 2**32 - 1, 0], b.seq)
                stranger.s.send(data)
                if is_garbage(data):
                    expected["rejected_garbage"] += 1
                    continue
                m = P.decode(data)
                if m.session == b.session:
                    expected["rejected_wrong_source"] += 1
                elif m.type == P.Msg.ENABLE:
                    expected["refused_busy"] += 1  # (a random session id: never the one used before)
                else:
                    expected["rejected_foreign"] += 1
            for _ in range(10):  # from the bridge's own socket: garbage only
                b.sock.send(invalid(rng, P.pack(P.Msg.WRITE, b.session, b.seq + 1, b.seq, value=value(rng))))
                expected["rejected_garbage"] += 1
            assert b.read() == first  # served; the plant never started: no WRITE was ever applied
            assert b.rig_flags == P.Flag.ENABLED and b.rig_voltage == 0.0
            while (r := stranger.recv(0)) is not None:
                assert r.flags in REFUSALS and r.counts0 == r.counts1 == 0 and r.value == 0.0
        assert b.safe_stop().safe
    finally:
        b.close()
        stranger.close()
        code, _out, err = emu.stop()
    assert code == 0, err
    status = json.loads((tmp_path / "emu.json").read_text())
    assert {k: status[k] for k in expected} == expected
    assert status["writes"] == 1 and status["last_received_voltage"] == 0.0 and status["rejected_out_of_order"] == 0


# ---------------------------------------------------------------- the bridge's side
def test_fuzz_the_bridge_parser():
    rng = random.Random(23)
    for _ in range(20000):
        good = valid(rng, rng.getrandbits(32), [rng.getrandbits(32)], rng.getrandbits(32))
        data = good if rng.random() < 0.3 else invalid(rng, good)
        try:
            m = P.decode(data)
        except P.ProtocolError as e:
            assert data != good and e.reason
            continue
        assert data == good and P.encode(m) == good


def test_fuzz_the_udp_backend():
    """Each READ is answered with fuzz from the rig's address (none of it acceptable: garbage,
    another session, another request's ack, a seq already seen, another type), a perfect forgery
    from another address, then the rig's STATE (extreme voltage and counts; sometimes flagged, or
    missing, or a refusal): the backend returns exactly the rig's reading, or its documented error."""
    rig = FakeRig()
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind(("127.0.0.2", 0))
    rng = random.Random(5)
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(4096, 2048, -1), timeout=1.0)
    sent = {}
    plan = {"mode": "reading"}
    outcomes = {"reading": 0, "watchdog": 0, "not enabled": 0, "timeout": 0, "refusal": 0}
    try:
        b.open()
        b.enable()
        bridge = b.sock.getsockname()

        def script(m):
            if m.type != P.Msg.READ:
                return []
            seen = rig.out_seq  # the last seq the backend accepted from the rig; fuzz carries at most seen + 5
            replies = []
            for _ in range(rng.randrange(0, 6)):
                kind = rng.randrange(5)
                c0, c1 = rng.choice(INT32), rng.choice(INT32)
                if kind == 0:
                    replies.append(invalid(rng, rig.state(m, seq=seen)))
                elif kind == 1:
                    replies.append(P.pack(P.Msg.STATE, m.session ^ (1 + rng.getrandbits(31)), seen + 5, m.seq,
                                          c0, c1, value(rng), int(P.Flag.ENABLED)))
                elif kind == 2:
                    replies.append(P.pack(P.Msg.STATE, m.session, seen + 5, m.seq - 1 - rng.randrange(3),
                                          c0, c1, value(rng), int(P.Flag.ENABLED)))
                elif kind == 3:
                    replies.append(P.pack(P.Msg.STATE, m.session, seen - rng.randrange(2), m.seq, c0, c1,
                                          value(rng), int(P.Flag.ENABLED)))
                else:
                    replies.append(P.pack(rng.choice([P.Msg.READ, P.Msg.WRITE, P.Msg.ENABLE, P.Msg.DISABLE]),
                                          m.session, seen + 5, m.seq, c0, c1, value(rng)))
            if rng.random() < 0.5:
                forger.sendto(P.pack(P.Msg.STATE, m.session, 2**32 - 1, m.seq, 1, 2, 7.5, int(P.Flag.ENABLED)), bridge)
            mode = plan["mode"]
            if mode == "timeout":
                sent[m.seq] = None  # no answer
                return replies
            if mode == "refusal":  # a refusal answering the READ, with a seq of its own (below the session's)
                flag = rng.choice(sorted(REFUSALS))
                sent[m.seq] = flag
                return replies + [P.pack(P.Msg.STATE, m.session, rng.randrange(1, 5), m.seq, 0, 0, 0.0, flag)]
            flags = {"reading": P.Flag.ENABLED | P.Flag.RUNNING, "not enabled": P.Flag.RUNNING,
                     "watchdog": P.Flag.ENABLED | P.Flag.RUNNING | P.Flag.WATCHDOG}[mode]
            c0, c1, v = rng.choice(INT32 + [rng.randrange(-5000, 5000)]), rng.choice(INT32), value(rng)
            sent[m.seq] = (c0, c1, v, flags)
            rig.out_seq += 10
            return replies + [P.pack(P.Msg.STATE, m.session, rig.out_seq, m.seq, c0, c1, v, int(flags))]

        rig.script = script
        for _ in range(300):
            plan["mode"] = rng.choices(list(outcomes), [80, 5, 5, 5, 5])[0]
            b.timeout = 0.05 if plan["mode"] == "timeout" else WAIT  # (a short wait for the missing answer)
            try:
                theta, alpha = b.read()
            except BackendWatchdog:
                assert sent[b.seq][3] & P.Flag.WATCHDOG
                outcomes["watchdog"] += 1
                continue
            except BackendRefusal as e:  # (before BackendError: it is one)
                assert plan["mode"] == "refusal"
                assert isinstance(e, BackendWrongSource) == (sent[b.seq] == P.Flag.WRONG_SOURCE), e
                outcomes["refusal"] += 1
                continue
            except BackendTimeout:
                assert plan["mode"] == "timeout" and sent[b.seq] is None
                outcomes["timeout"] += 1
                continue
            except BackendError as e:
                assert "no longer holds this session" in str(e) and not sent[b.seq][3] & P.Flag.ENABLED
                outcomes["not enabled"] += 1
                continue
            c0, c1, v, _flags = sent[b.seq]
            assert b.counts == (c0, c1) and (theta, alpha) == b.enc.angles(c0, c1)
            assert math.isfinite(theta) and math.isfinite(alpha)
            assert b.rig_voltage == v or (math.isnan(v) and math.isnan(b.rig_voltage))
            outcomes["reading"] += 1
        assert outcomes["reading"] > 200 and min(outcomes.values()) > 0, outcomes
        st = b.stats()
        assert st["rejected_garbage"] > 50 and st["rejected_foreign"] > 100 and st["rejected_late"] > 50
        assert st["rejected_duplicate"] + st["rejected_out_of_order"] > 50
        # a rig that answers NaN for the voltage applied: 0 V is not taken as confirmed
        rig.script = lambda m: ([] if m.type == P.Msg.WRITE else
                                [P.pack(P.Msg.STATE, m.session, rig.out_seq + m.seq, m.seq, 0, 0, math.nan,
                                        0 if m.type == P.Msg.DISABLE else int(P.Flag.ENABLED))])
        report = b.safe_stop()
        assert not report.zero_confirmed and report.disabled and "0 V sent but NOT confirmed" in report.describe()
    finally:
        b.close()
        forger.close()
        rig.close()


@pytest.mark.parametrize("seed", range(3))
def test_fuzz_the_receive_check_of_the_backend(seed):
    """The backend's address check on its own (as on a system whose kernel lets a datagram from
    another address reach a connected socket): fuzz from another address never counts as a reply."""
    rig = FakeRig()
    rng = random.Random(seed)
    b = UDPBackend("127.0.0.1", rig.port, EncoderMap(4096, 4096, 1), timeout=1.0)
    b.timeout = WAIT
    try:
        b.open()
        b.enable()
        real = b.sock
        for _ in range(30):
            forged = [fuzz(rng, b.session, [2**32 - 1, b.seq + 5], b.seq + 1, (P.Msg.STATE,))
                      for _ in range(rng.randrange(1, 5))]

            class Sock:
                def recvfrom(self, n, forged=forged):
                    return (forged.pop(0), ("127.0.0.1", rig.port + 1)) if forged else real.recvfrom(n)

                def __getattr__(self, name):
                    return getattr(real, name)

            b.sock = Sock()
            n = b.stats()["rejected_wrong_source"]
            k = len(forged)
            rig.script = lambda m: [rig.state(m, c0=1024, c1=2048)]
            b.read()
            assert b.counts == (1024, 2048) and b.stats()["rejected_wrong_source"] == n + k
        b.sock = real
    finally:
        b.close()
        rig.close()
