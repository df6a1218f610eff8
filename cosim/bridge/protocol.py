"""The bridge's UDP datagram protocol (version 1): one fixed 40-byte datagram, network byte order.

======  ====  =======  ==================================================================
offset  size  type     field
======  ====  =======  ==================================================================
0       4     bytes    magic ``b"RPND"``
4       1     uint8    version (1)
5       1     uint8    message type (:class:`Msg`)
6       2     uint16   flags (:class:`Flag`; STATE only, 0 otherwise)
8       4     uint32   session: random, chosen by the controller side at ENABLE
12      4     uint32   seq: sequence number of the sender, strictly increasing in a session
16      4     uint32   ack: STATE: seq of the request answered; WRITE: seq of the READ whose
                       STATE the voltage was computed from; else 0
20      4     int32    counts0: arm encoder (STATE), else 0
24      4     int32    counts1: pendulum encoder, 0 = hanging down (STATE), else 0
28      8     float64  value: WRITE: voltage (V); STATE: voltage being applied (V);
                       ENABLE: requested watchdog timeout (s, 0 = the rig's default)
36      4     uint32   CRC-32 (zlib) of bytes 0..35
======  ====  =======  ==================================================================

Exchange (request/response: the controller side's clock is the only sample clock):

* ENABLE -> STATE: starts a session (amplifier on), ``value`` = the watchdog timeout requested
  (0 = the rig's default, else within [5 ms, 1 s]).  While a session is active (until its DISABLE,
  or until none of its datagrams has arrived for the rig's session timeout), an ENABLE of another
  session is refused: the STATE answering it has flag BUSY and not ENABLED.  A watchdog value out
  of range is refused the same way with flag BAD_REQUEST, and a session id the rig has seen
  before with flag USED_SESSION (a replayed capture of an old session cannot re-enable the rig).
  A refusal carries no counts and no voltage.  Datagrams of other sessions are rejected.  The
  plant of an emulated rig is frozen from ENABLE until the session's first WRITE.
* A session is bound to the source (address, port) whose ENABLE opened it.  A datagram carrying
  the session's id from any other source is refused, whatever its type: ENABLE, READ, WRITE and
  DISABLE get a STATE flagged WRONG_SOURCE (no counts, no voltage, not ENABLED), a STATE gets
  nothing; it is counted and changes nothing of the session (voltage, sequence numbers, watchdog,
  session timeout).  The controller side accepts datagrams only from the address it sent to, and
  takes a refusal (:data:`REFUSALS`) answering its pending request whatever its seq (refusals
  have their own sequence numbers), never as the rig's state.
* READ -> STATE: the rig answers with its current encoder counts (``ack`` = READ's seq).
* WRITE (no answer): the voltage to hold until the next WRITE.  No valid WRITE within the
  watchdog timeout sets 0 V (flag WATCHDOG in later STATEs; the controller side ends its run when
  it sees it).  A WRITE of exactly 0 V from the session is always applied, whatever its age.
* DISABLE -> STATE: 0 V, amplifier off, session over.

Validation (both sides): wrong size, magic, version, type or CRC is *garbage*; a seq equal to the
last accepted one is a *duplicate*; a lower seq is *out of order*; a STATE whose ``ack`` is not the
request being waited for, or a WRITE whose ``ack`` is not the last READ answered or that arrives
more than the rig's maximum age after that answer, is *late* (except a WRITE of 0 V).  Rejected datagrams are counted,
never applied.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum, IntFlag

MAGIC = b"RPND"
VERSION = 1
_HEAD = struct.Struct("!4sBBHIIIiid")
_CRC = struct.Struct("!I")
SIZE = _HEAD.size + _CRC.size  # 40


class Msg(IntEnum):
    ENABLE = 1
    DISABLE = 2
    READ = 3
    WRITE = 4
    STATE = 5


class Flag(IntFlag):
    NONE = 0
    ENABLED = 1  # amplifier enabled (a session is open)
    WATCHDOG = 2  # the watchdog expired in this session: 0 V until the next valid WRITE
    RUNNING = 4  # the emulated plant is running (after the first WRITE)
    BUSY = 8  # ENABLE refused: another session is active
    BAD_REQUEST = 16  # ENABLE refused: the requested watchdog timeout is out of range
    USED_SESSION = 32  # ENABLE refused: that session id was used before (session ids are single-use)
    WRONG_SOURCE = 64  # refused: the session is bound to another source address and port

REFUSALS = Flag.BUSY | Flag.BAD_REQUEST | Flag.USED_SESSION | Flag.WRONG_SOURCE  # a STATE that is a refusal

WATCHDOG_RANGE = (5e-3, 1.0)  # s: the watchdog timeouts a rig accepts at ENABLE (0 = its default)


class ProtocolError(ValueError):
    """A datagram that is not a valid message (garbage); ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Message:
    type: Msg
    session: int
    seq: int
    ack: int = 0
    counts0: int = 0
    counts1: int = 0
    value: float = 0.0
    flags: int = 0


def encode(m: Message) -> bytes:
    head = _HEAD.pack(MAGIC, VERSION, int(m.type), int(m.flags) & 0xFFFF, m.session & 0xFFFFFFFF,
                      m.seq & 0xFFFFFFFF, m.ack & 0xFFFFFFFF, int(m.counts0), int(m.counts1), float(m.value))
    return head + _CRC.pack(zlib.crc32(head))


def pack(type_: Msg, session: int, seq: int, ack: int = 0, counts0: int = 0, counts1: int = 0,
         value: float = 0.0, flags: int = 0) -> bytes:
    """:func:`encode` without building a :class:`Message` (the hot path)."""
    head = _HEAD.pack(MAGIC, VERSION, type_, flags, session, seq, ack, counts0, counts1, value)
    return head + _CRC.pack(zlib.crc32(head))


def decode(data: bytes) -> Message:
    """The message in ``data``; :class:`ProtocolError` if it is garbage."""
    if len(data) != SIZE:
        raise ProtocolError(f"size {len(data)} != {SIZE}")
    head = data[: _HEAD.size]
    (crc,) = _CRC.unpack_from(data, _HEAD.size)
    if zlib.crc32(head) != crc:
        raise ProtocolError("bad CRC")
    magic, version, type_, flags, session, seq, ack, c0, c1, value = _HEAD.unpack(head)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}")
    if version != VERSION:
        raise ProtocolError(f"unsupported version {version}")
    try:
        t = Msg(type_)
    except ValueError:
        raise ProtocolError(f"unknown message type {type_}") from None
    return Message(t, session, seq, ack, c0, c1, value, flags)


class SeqFilter:
    """Accepts strictly increasing sequence numbers; counts duplicates and out-of-order ones."""

    def __init__(self):
        self.last: int | None = None
        self.duplicate = 0
        self.out_of_order = 0

    def reset(self, seq: int | None = None) -> None:
        self.last = seq

    def accept(self, seq: int) -> bool:
        if self.last is not None:
            if seq == self.last:
                self.duplicate += 1
                return False
            if seq < self.last:
                self.out_of_order += 1
                return False
        self.last = seq
        return True


def source(addr) -> tuple:
    """The source a session is bound to, from a socket address: (host, port), and the scope id of
    an IPv6 address (its flow label is not part of the source)."""
    return (addr[0], addr[1]) if len(addr) < 4 else (addr[0], addr[1], addr[3])


def parse_udp_uri(uri: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); ValueError with a readable reason otherwise."""
    if not uri.startswith("udp://"):
        raise ValueError(f"{uri!r} is not a udp://HOST:PORT address")
    rest = uri[len("udp://"):].rstrip("/")
    if rest.startswith("["):  # [IPv6]:port
        host, sep, port = rest[1:].partition("]:")
    else:
        host, sep, port = rest.rpartition(":")
    if not sep or not port:
        raise ValueError(f"{uri!r}: no port; give the address as udp://HOST:PORT")
    host = host or default_host
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{uri!r}: the port {port!r} is not a number") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{uri!r}: port {p} out of range")
    return host, p
