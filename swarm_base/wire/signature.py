"""MAVLink 2 signature checking that a forged packet cannot poison.

pymavlink 2.4.x's ``MAVLink.check_signature`` stores a stream's timestamp *before* comparing the
HMAC, so one packet with a wrong signature and a far-future timestamp makes every later genuine
packet of that (link id, sysid, compid) stream look like a replay. ``SignatureVerifier`` does the
check in the order MAVLink's signing spec means: HMAC first; only an authentic packet may then
be judged by its timestamp (strictly rising per stream; a stream not seen before is refused when
its timestamp is more than one minute behind ours) and only an accepted one updates any state.

It plugs into a pymavlink ``MAVLink`` object (``install``), so the parser, CRC checks and
``allow_unsigned_callback`` stay pymavlink's. Both the emulator and the ground station use it;
it has no I/O and imports nothing from ``gcs``. Per sysid it counts what was refused and
why, so a ground station can say "vehicle 3 answers, but its packets are signed with another key".
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from dataclasses import dataclass, field
from typing import Any

SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z
#: a new stream may start at most this far (10 µs units) behind our own timestamp: one minute
NEW_STREAM_WINDOW = 60 * 100_000
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + HMAC (6)
MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEARTBEAT_ID = 0
_TS = struct.Struct("<IH")


def timestamp_now() -> int:
    """The signing timestamp of this moment (10 µs units since 2015-01-01 UTC)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


def signature_hmac(key: bytes, packet_without_hmac: bytes) -> bytes:
    """The 6-byte MAVLink 2 signature: SHA-256 over key + packet (up to the timestamp)."""
    return hashlib.sha256(bytes(key) + bytes(packet_without_hmac)).digest()[:6]


@dataclass(frozen=True)
class PacketHeader:
    """The fields of a raw packet that say who sent it (v1 or v2)."""

    sysid: int
    compid: int
    msgid: int
    signed: bool


def packet_header(buf: bytes | bytearray) -> PacketHeader | None:
    """Sender, message id and signed flag of a raw packet; None if too short to tell."""
    if len(buf) >= 10 and buf[0] == MAGIC_V2:
        msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
        return PacketHeader(buf[5], buf[6], msgid, bool(buf[2] & 0x01))
    if len(buf) >= 6 and buf[0] == MAGIC_V1:
        return PacketHeader(buf[3], buf[4], buf[5], False)
    return None


@dataclass
class PeerAuth:
    """What one sysid sent that did not pass (and passed) the signature check."""

    good: int = 0
    bad_signature: int = 0  # HMAC does not match our key: another key, or forged
    replayed: int = 0  # authentic, but its timestamp did not rise on its stream
    stale_new_stream: int = 0  # authentic, a new stream more than a minute behind us
    unsigned: int = 0  # no signature at all, refused
    heartbeats_bad_signature: int = 0
    heartbeats_unsigned: int = 0


@dataclass
class SignatureVerifier:
    """HMAC-first MAVLink 2 signature check with per-stream replay protection."""

    key: bytes
    #: (link id, sysid, compid) -> last accepted timestamp
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    peers: dict[int, PeerAuth] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(self.key)}")
        self.key = bytes(self.key)

    def peer(self, sysid: int) -> PeerAuth:
        auth = self.peers.get(sysid)
        if auth is None:
            auth = self.peers[sysid] = PeerAuth()
        return auth

    def check(self, msgbuf: bytes | bytearray, sysid: int, compid: int, local_ts: int) -> bool:
        """Whether a signed packet is authentic and fresh; ``local_ts`` is our own timestamp.

        Nothing is stored unless the packet is accepted, so a forgery changes no state.
        """
        if len(msgbuf) < SIGNATURE_LEN + 10:
            self.peer(sysid).bad_signature += 1
            return False
        head = packet_header(msgbuf)
        is_heartbeat = head is not None and head.msgid == HEARTBEAT_ID
        expected = signature_hmac(self.key, msgbuf[:-6])
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            auth = self.peer(sysid)
            auth.bad_signature += 1
            auth.heartbeats_bad_signature += int(is_heartbeat)
            return False
        link_id = msgbuf[-SIGNATURE_LEN]
        low, high = _TS.unpack(bytes(msgbuf[-12:-6]))
        ts = low | (high << 32)
        stream = (link_id, sysid, compid)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                self.peer(sysid).replayed += 1
                return False
        elif ts + NEW_STREAM_WINDOW < max(local_ts, timestamp_now()):
            self.peer(sysid).stale_new_stream += 1
            return False
        self.streams[stream] = ts
        self.peer(sysid).good += 1
        return True

    def note_unsigned(self, buf: bytes | bytearray) -> None:
        """Count a packet refused for carrying no signature (called by the link's parser)."""
        head = packet_header(buf)
        if head is None or head.signed:
            return
        auth = self.peer(head.sysid)
        auth.unsigned += 1
        auth.heartbeats_unsigned += int(head.msgid == HEARTBEAT_ID)

    def install(self, mav: Any) -> None:
        """Make pymavlink object ``mav`` check incoming signatures with this verifier.

        pymavlink's decoder calls ``self.check_signature(msgbuf, sysid, compid)``; an instance
        attribute of that name takes precedence over its own (timestamp-first) method. Our own
        timestamp only moves up to an accepted packet's, as the spec asks.
        """
        mav.signing.secret_key = self.key

        def check_signature(msgbuf: bytearray, sysid: int, compid: int) -> bool:
            ok = self.check(msgbuf, sysid, compid, mav.signing.timestamp)
            if ok:
                low, high = _TS.unpack(bytes(msgbuf[-12:-6]))
                mav.signing.timestamp = max(mav.signing.timestamp, low | (high << 32))
            return ok

        mav.check_signature = check_signature
        mav.signature_verifier = self


__all__ = [
    "NEW_STREAM_WINDOW",
    "PacketHeader",
    "PeerAuth",
    "SignatureVerifier",
    "packet_header",
    "signature_hmac",
    "timestamp_now",
]
