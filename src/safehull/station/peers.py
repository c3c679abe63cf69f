"""Follower-to-follower messages, for a follower running on its own computer.

``safehull follower --id I`` runs follower I's law as its own process. It hears what the
paper's Algorithm 3.5 lets it hear, from the other followers' processes over UDP: each
broadcasts, every tick, its own measurement x_j, v_j and its FTO estimate v_hat_jd (its
graph neighbours use all three, the others x_j, v_j for the safety rows), with its phase
of the flight (so the team agrees on a common start and learns who is landing).

One datagram per message, little-endian, 100 bytes then a tag::

    magic "SHP1" | follower u8 (1-based) | phase u8 | flags u16 | seq u32
    | sent_s f64 (sender's wall clock) | ready_at_s f64 | x, v, v_hat 9 x f64 (ENU, SI)
    | tag: HMAC-SHA256 (first 16 bytes) with the shared key, else CRC-32

A message that fails its tag, comes from an unknown follower or is older (by ``seq``)
than one already heard is dropped and counted, so the newest message of each peer is the
one held. Times are wall-clock (``time.time``): processes on one machine share it; on
several, synchronise the clocks (NTP or PTP) well below the tick.
"""

from __future__ import annotations

import hashlib
import hmac
import socket
import struct
import threading
import time
import zlib
from typing import NamedTuple

import numpy as np

from safehull.station.faults import DelayLine, LinkFaults

MAGIC = b"SHP1"
_BODY = struct.Struct("<4sBBHIdd9d")
_CRC = struct.Struct("<I")
_HMAC_BYTES = 16

#: Phases of a follower's flight, as it announces them.
#: LANDING: a failsafe or an abort (the others make it an obstacle); DONE: the mission
#: ended and it lands with everyone.
CONNECTING, READY, FLYING, LANDING, DONE = range(5)
PHASE_NAMES = ("connecting", "ready", "flying", "landing", "done")


class PeerMessage(NamedTuple):
    """What one follower announces (units SI, ENU)."""

    follower: int  # 0-based
    phase: int
    seq: int
    sent_s: float  # sender's wall clock
    ready_at_s: float  # when it reached the start and holds there (nan: not yet)
    x: np.ndarray  # (3,) m
    v: np.ndarray  # (3,) m/s
    vhat: np.ndarray  # (3,) its v_hat_d, m/s


def pack_message(msg: PeerMessage, key: bytes | None = None) -> bytes:
    body = _BODY.pack(
        MAGIC, msg.follower + 1, msg.phase, 0, msg.seq & 0xFFFFFFFF, msg.sent_s, msg.ready_at_s,
        *np.asarray(msg.x, float), *np.asarray(msg.v, float), *np.asarray(msg.vhat, float),
    )  # fmt: skip
    if key is not None:
        return body + hmac.new(key, body, hashlib.sha256).digest()[:_HMAC_BYTES]
    return body + _CRC.pack(zlib.crc32(body))


def unpack_message(data: bytes, key: bytes | None = None) -> PeerMessage | None:
    """The message, or None if it is malformed or its tag does not check."""
    size = _BODY.size + (_HMAC_BYTES if key is not None else _CRC.size)
    if len(data) != size:
        return None
    body, tag = data[: _BODY.size], data[_BODY.size :]
    if key is not None:
        if not hmac.compare_digest(tag, hmac.new(key, body, hashlib.sha256).digest()[:_HMAC_BYTES]):
            return None
    elif _CRC.unpack(tag)[0] != zlib.crc32(body):
        return None
    magic, follower, phase, _flags, seq, sent, ready, *values = _BODY.unpack(body)
    if magic != MAGIC or follower < 1 or phase >= len(PHASE_NAMES):
        return None
    values = np.array(values)
    return PeerMessage(follower - 1, phase, seq, sent, ready, values[:3], values[3:6], values[6:])


def parse_address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


class PeerLink:
    """Follower ``me``'s UDP socket to the other followers' processes.

    Parameters
    ----------
    me : int, 0-based follower index
    addresses : list of (host, port), every follower's listening address (index: follower)
    key : bytes or None, the shared key that signs every message
    faults : LinkFaults, emulated on what this follower sends (each destination alone)
    clock : the wall clock shared by the team, s
    """

    def __init__(self, me, addresses, key=None, faults=None, clock=time.time):
        self.me = me
        self.addresses = [tuple(a) for a in addresses]
        self.key = key
        self.clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(self.addresses[me])
        self.sock.setblocking(False)
        faults = faults or LinkFaults()
        self.out = DelayLine(faults, np.random.default_rng(faults.seed + 7919 * (me + 1)))
        # An emulated delay is kept by a sender thread (not at this follower's next tick,
        # which would round every delay up to the tick).
        self._wake = threading.Condition()
        self._closed = False
        self._sender = None
        if faults.delay_s > 0 or faults.jitter_s > 0:
            self._sender = threading.Thread(target=self._send_when_due, daemon=True)
            self._sender.start()
        self.seq = 0
        self.last_seq = [-1] * len(self.addresses)
        self.rejected = 0  # bad tag, unknown sender, or older than one held
        #: with ``recording`` on (the mission), each accepted message's age when read
        #: (read time - sent time, s): the delay of the link plus the wait for the tick
        self.recording = False
        self.delays: list[float] = []

    def send(self, phase: int, ready_at_s: float, x, v, vhat) -> None:
        """Announce this follower's state to every other follower."""
        self.seq += 1
        now = self.clock()
        data = pack_message(
            PeerMessage(self.me, phase, self.seq, now, ready_at_s, x, v, vhat), self.key
        )
        with self._wake:
            for j, address in enumerate(self.addresses):
                if j != self.me:
                    self.out.push(now, (data, address))
            self._wake.notify()
        if self._sender is None:
            self.flush()

    def flush(self) -> None:
        with self._wake:
            due = list(self.out.due(self.clock()))
        for data, address in due:
            try:
                self.sock.sendto(data, address)
            except OSError:  # nobody listening yet: UDP, the next message will do
                pass

    def _send_when_due(self) -> None:
        while True:
            with self._wake:
                if self._closed:
                    return
                queue = self.out.queue
                wait = queue[0][0] - self.clock() if queue else 0.1
                if wait > 0:
                    self._wake.wait(min(wait, 0.1))
            self.flush()

    def receive(self) -> list[PeerMessage]:
        """Every message waiting, oldest first, the stale and the forged dropped."""
        if self._sender is None:
            self.flush()
        heard = []
        while True:
            try:
                data, _ = self.sock.recvfrom(512)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. an ICMP error reported on the socket: read again next tick
                break
            msg = unpack_message(data, self.key)
            if (
                msg is None
                or msg.follower == self.me
                or msg.follower >= len(self.addresses)
                or msg.seq <= self.last_seq[msg.follower]
            ):
                self.rejected += 1
                continue
            self.last_seq[msg.follower] = msg.seq
            if self.recording:
                self.delays.append(self.clock() - msg.sent_s)
            heard.append(msg)
        return heard

    def close(self) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify()
        if self._sender is not None:
            self._sender.join(timeout=1.0)
        self.sock.close()
