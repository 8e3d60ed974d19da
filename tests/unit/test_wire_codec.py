"""The vectorised codec against pymavlink, byte for byte and field for field.

pymavlink is the reference: every packet the fast encoder writes must be the bytes pymavlink's
``pack`` writes for the same message, sequence number and signing state, and every frame the
fast decoder reads must carry the fields pymavlink's parser reads. Damaged input (garbage, bit
flips, cut tails) must be counted and skipped, never raise, and never hide a good packet.
"""

from __future__ import annotations

from typing import Any
from unittest.mock import patch

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm_base.wire import batch_decode as fd
from swarm_base.wire import codec as fc

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
#: decoded on the fast path, plus three that are not (they must come back as ``others``)
FAST = {s.name: s for s in fc.TELEMETRY}
OTHER = {n: fc.message_spec(n) for n in ("COMMAND_ACK", "ATTITUDE", "HOME_POSITION")}
ALL = {**FAST, **OTHER}


def _scalar(dt: np.dtype[Any]) -> st.SearchStrategy[Any]:
    if dt.kind in "ui":
        info = np.iinfo(dt)
        return st.one_of(st.just(0), st.integers(int(info.min), int(info.max)))
    return st.one_of(st.just(0.0), st.floats(width=8 * dt.itemsize))


def _value(dt: np.dtype[Any]) -> st.SearchStrategy[Any]:
    """Random values of one field; zero often, so that trailing-zero trimming varies."""
    if dt.subdtype is None:
        return _scalar(dt)
    base, shape = dt.subdtype
    return st.lists(_scalar(base), min_size=shape[0], max_size=shape[0])


def fields_of(spec: fc.MessageSpec) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({k: _value(spec.dtype.fields[k][0]) for k in spec.fields})


def _msg(name: str, values: dict[str, Any]) -> Any:
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    return cls(*(values[k] for k in cls.fieldnames))


def _mav(sysid: int, compid: int, seq: int, signing: tuple[bytes, int, int] | None) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    if signing is not None:
        mav.signing.secret_key, mav.signing.link_id, mav.signing.timestamp = signing
        mav.signing.sign_outgoing = True
    return mav


def _same(ours: Any, theirs: Any, dt: np.dtype[Any]) -> bool:
    """Equal as the wire holds them (floats by bit pattern, so NaN equals its own NaN)."""
    return np.array(ours, dtype=dt).tobytes() == np.array(theirs, dtype=dt).tobytes()


signings = st.one_of(
    st.none(),
    st.tuples(st.binary(min_size=32, max_size=32), st.integers(0, 255), st.integers(0, 2**47)),
)


# ------------------------------------------------------------------------------------ encode
@SETTINGS
@given(
    rows=st.lists(fields_of(fc.SET_POSITION_TARGET_LOCAL_NED), min_size=1, max_size=12),
    seq=st.integers(0, 255),
    src=st.tuples(st.integers(0, 255), st.integers(0, 255)),
    signing=signings,
    by_columns=st.booleans(),
)
def test_encode_equals_pymavlink(
    rows: list[dict[str, Any]],
    seq: int,
    src: tuple[int, int],
    signing: tuple[bytes, int, int] | None,
    by_columns: bool,
) -> None:
    """Either CRC path (a C call per packet, or numpy column steps above ROW_CRC_MAX)."""
    with patch.object(fc, "ROW_CRC_MAX", -1 if by_columns else fc.ROW_CRC_MAX):
        _encode_equals_pymavlink(rows, seq, src, signing)


def _encode_equals_pymavlink(
    rows: list[dict[str, Any]],
    seq: int,
    src: tuple[int, int],
    signing: tuple[bytes, int, int] | None,
) -> None:
    spec = fc.SET_POSITION_TARGET_LOCAL_NED
    mav = _mav(*src, seq, signing)
    expected = []
    for values in rows:
        expected.append(_msg(spec.name, values).pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    columns = {k: np.array([r[k] for r in rows], dtype=spec.dtype.fields[k][0]) for k in rows[0]}
    enc = fc.encode(
        spec,
        columns,
        len(rows),
        seq=seq,
        src_system=src[0],
        src_component=src[1],
        signing=fc.Signing(*signing) if signing else None,
    )
    assert enc.packets() == expected
    assert enc.buf == b"".join(expected)
    assert enc.next_seq == mav.seq
    assert enc.next_timestamp == (mav.signing.timestamp if signing else None)


def test_velocity_setpoints_equal_the_link_messages() -> None:
    """The helper the flight uses builds what ``gcs.link.wire.setpoints.velocity_setpoint``
    builds."""
    from gcs.link.wire.setpoints import VELOCITY_ONLY_TYPE_MASK, velocity_setpoint

    v = np.array([[1.5, -2.0, 0.0], [0.0, 0.0, 0.0], [3.25, 0.0, -1.0]])
    mav = _mav(255, 190, 250, None)
    expected = []
    for i, (vn, ve, vd) in enumerate(v.tolist()):
        expected.append(velocity_setpoint(4242, i + 1, 0, vn, ve, vd).pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    enc = fc.encode_velocity_setpoints(
        4242,
        [1, 2, 3],
        0,
        v,
        type_mask=VELOCITY_ONLY_TYPE_MASK,
        coordinate_frame=mavlink.MAV_FRAME_LOCAL_NED,
        seq=250,
        src_system=255,
        src_component=190,
    )
    assert enc.packets() == expected
    assert enc.next_seq == 253


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.binary(max_size=300), st.integers(0, 255)), max_size=20))
def test_crc_spans_equals_x25(rows: list[tuple[bytes, int]]) -> None:
    data = np.frombuffer(b"".join(r for r, _ in rows) + bytes(300), dtype=np.uint8)
    lengths = np.array([len(r) for r, _ in rows], dtype=np.int64)
    starts = np.cumsum([0, *lengths])[:-1].astype(np.int64)
    extra = np.array([e for _, e in rows], dtype=np.int64)
    crc = fc.crc_spans(data, starts, lengths, extra)
    assert crc.tolist() == [mavlink.x25crc(r + bytes([e])).crc for r, e in rows]


# ------------------------------------------------------------------------------------ decode
@st.composite
def packets(draw: st.DrawFn, max_size: int = 12) -> list[bytes]:
    """pymavlink-packed packets of mixed types, senders, versions and signing states."""
    out = []
    for _ in range(draw(st.integers(1, max_size))):
        name = draw(st.sampled_from(sorted(ALL)))
        values = draw(fields_of(ALL[name]))
        sysid, compid, seq = (draw(st.integers(0, 255)) for _ in range(3))
        v1 = draw(st.integers(0, 9)) == 0
        mav = _mav(sysid, compid, seq, None if v1 else draw(signings))
        out.append(_msg(name, values).pack(mav, force_mavlink1=v1))
    return out


def _check_against_pymavlink(buf: bytes, dec: fd.Decoded) -> None:
    """Every decoded frame is one pymavlink parses alone, with the fields pymavlink reads."""
    ref = {}
    for i in range(dec.frames.size):
        frame = dec.frame_bytes(buf, i)
        parsed = mavlink.MAVLink(None).parse_buffer(frame)
        assert parsed is not None and len(parsed) == 1
        m = parsed[0]
        f = dec.frames[i]
        assert m.get_msgId() == f["msgid"]
        assert (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (
            f["sysid"],
            f["compid"],
            f["seq"],
        )
        assert bool(f["signed"]) == bool(frame[0] == 0xFD and frame[2] & 1)
        if f["signed"]:
            assert f["link_id"] == frame[-13]
            assert f["timestamp"] == int.from_bytes(frame[-12:-6], "little")
        ref[i] = m
    seen = set()
    for name, records in dec.messages.items():
        spec = FAST[name]
        for rec in records:
            m = ref[int(rec["frame"])]
            seen.add(int(rec["frame"]))
            assert m.get_type() == name
            assert (rec["sysid"], rec["compid"], rec["seq"]) == (
                m.get_srcSystem(),
                m.get_srcComponent(),
                m.get_seq(),
            )
            for k in spec.fields:
                assert _same(rec[k], getattr(m, k), spec.dtype.fields[k][0]), (name, k)
    assert seen | set(dec.others.tolist()) == set(range(dec.frames.size))
    assert not seen & set(dec.others.tolist())


@SETTINGS
@given(pkts=packets())
def test_decode_equals_pymavlink(pkts: list[bytes]) -> None:
    buf = b"".join(pkts)
    dec = fd.decode(buf)
    assert dec.stats == fd.DecodeStats(frames=len(pkts))
    assert dec.tail == len(buf)
    offsets = np.cumsum([0, *map(len, pkts)])[:-1]
    assert dec.frames["start"].tolist() == offsets.tolist()
    parsed = mavlink.MAVLink(None).parse_buffer(buf)
    assert [m.get_msgbuf() for m in parsed] == pkts  # pymavlink reads the same packets
    _check_against_pymavlink(buf, dec)


def _recovered(pkts: list[bytes], at: list[int], buf: bytes, dec: fd.Decoded) -> None:
    """Each intact packet is decoded at its offset, unless a frame that is not one of them
    (garbage whose CRC happens to pass) covers its start."""
    found = dict(zip(dec.frames["start"].tolist(), dec.frames["length"].tolist(), strict=True))
    for p, a in zip(pkts, at, strict=True):
        if buf[a : a + len(p)] != p:
            continue  # damaged
        if found.get(a) == len(p):
            continue
        originals = set(zip(at, map(len, pkts), strict=True))
        assert any(s < a < s + n and (s, n) not in originals for s, n in found.items())


@SETTINGS
@given(
    pkts=packets(),
    junk=st.lists(st.binary(max_size=40), min_size=1, max_size=13),
    markers=st.booleans(),
)
def test_garbage_between_packets(pkts: list[bytes], junk: list[bytes], markers: bool) -> None:
    if not markers:  # no start marker in the garbage: the exact counts are known
        junk = [j.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x01") for j in junk]
    parts, at, pos = [], [], 0
    for i, p in enumerate(pkts):
        g = junk[i % len(junk)]
        parts += [g, p]
        at.append(pos + len(g))
        pos += len(g) + len(p)
    buf = b"".join(parts)
    dec = fd.decode(buf)
    _recovered(pkts, at, buf, dec)
    _check_against_pymavlink(buf, dec)
    if not markers:
        assert dec.stats == fd.DecodeStats(
            frames=len(pkts), garbage_bytes=len(buf) - sum(map(len, pkts))
        )


@SETTINGS
@given(pkts=packets(), flips=st.lists(st.tuples(st.integers(0), st.integers(0, 7)), max_size=4))
def test_bit_flips(pkts: list[bytes], flips: list[tuple[int, int]]) -> None:
    buf = bytearray(b"".join(pkts))
    for byte, bit in flips:
        buf[byte % len(buf)] ^= 1 << bit
    at = np.cumsum([0, *map(len, pkts)])[:-1].tolist()
    dec = fd.decode(bytes(buf))
    _recovered(pkts, at, bytes(buf), dec)
    _check_against_pymavlink(bytes(buf), dec)
    damaged = sum(bytes(buf[a : a + len(p)]) != p for p, a in zip(pkts, at, strict=True))
    assert dec.stats.frames >= len(pkts) - damaged


@SETTINGS
@given(pkts=packets(), cut=st.integers(1))
def test_cut_tail(pkts: list[bytes], cut: int) -> None:
    full = b"".join(pkts)
    buf = full[: cut % len(full)]
    at = np.cumsum([0, *map(len, pkts)]).tolist()
    whole = [p for p, end in zip(pkts, at[1:], strict=True) if end <= len(buf)]
    dec = fd.decode(buf)
    _recovered(whole, at[: len(whole)], buf, dec)
    _check_against_pymavlink(buf, dec)
    if dec.stats.frames == len(whole) and len(buf) not in at:
        assert dec.stats.truncated == 1
        assert dec.tail == at[len(whole)]  # a stream link keeps the cut packet's start


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=2000))
def test_random_bytes_never_raise(buf: bytes) -> None:
    dec = fd.decode(buf)
    _check_against_pymavlink(buf, dec)
    assert 0 <= dec.stats.garbage_bytes <= len(buf)
    assert 0 <= dec.tail <= len(buf)


def test_empty_and_tiny_buffers() -> None:
    for buf in (b"", b"\xfd", b"\xfe", b"\xfd\x09", bytes(5)):
        dec = fd.decode(buf)
        assert dec.stats.frames == 0
        assert dec.stats.truncated == int(buf[:1] in (b"\xfd", b"\xfe"))


# ------------------------------------------------------------------------------- signatures
@SETTINGS
@given(pkts=packets(), key=st.binary(min_size=32, max_size=32), wrong=st.booleans())
def test_signature_ok(pkts: list[bytes], key: bytes, wrong: bool) -> None:
    """Frames signed with ``key`` pass, others (unsigned, another key, a flipped HMAC) fail."""
    spec = fc.SET_POSITION_TARGET_LOCAL_NED
    signing = fc.Signing(key, 7, 123_456)
    enc = fc.encode(spec, {"vx": 1.0}, 3, seq=0, src_system=1, src_component=1, signing=signing)
    mine = bytearray(enc.buf)
    if wrong:
        mine[-1] ^= 0x80  # the last packet's HMAC
    buf = b"".join(pkts) + bytes(mine)
    dec = fd.decode(buf, specs=[spec])
    ok = fd.signature_ok(buf, dec.frames, key)
    assert ok[-3:].tolist() == [True, True, not wrong]
    assert not ok[~dec.frames["signed"]].any()


def test_signature_ok_matches_the_verifier() -> None:
    from swarm_base.wire.signature import SignatureVerifier, timestamp_now

    key = bytes(range(32))
    t0 = timestamp_now()
    enc = fc.encode(
        fc.SET_POSITION_TARGET_LOCAL_NED,
        {"vz": -1.0},
        4,
        seq=0,
        src_system=9,
        src_component=1,
        signing=fc.Signing(key, 2, t0),
    )
    verifier = SignatureVerifier(key)
    assert all(verifier.check(p, 9, 1, t0) for p in enc.packets())
    dec = fd.decode(enc.buf, specs=[])
    assert fd.signature_ok(enc.buf, dec.frames, key).all()
    assert dec.frames["timestamp"].tolist() == [t0 + i for i in range(4)]


# ---------------------------------------------------------------------------------- helpers
def test_latest_by_source_keeps_the_last_per_sender() -> None:
    rows = []
    for sysid, lat in ((1, 10), (2, 20), (1, 11), (3, 30), (2, 21)):
        m = mavlink.MAVLink_global_position_int_message(0, lat, 1, 2, 3, 0, 0, 0, 0)
        rows.append(m.pack(_mav(sysid, 1, 0, None)))
    recs = fd.decode(b"".join(rows)).messages["GLOBAL_POSITION_INT"]
    last = fd.latest_by_source(recs)
    assert list(zip(last["sysid"].tolist(), last["lat"].tolist(), strict=True)) == [
        (1, 11),
        (3, 30),
        (2, 21),
    ]
    assert fd.latest_by_source(recs[:0]).size == 0


@pytest.mark.parametrize("name", sorted(ALL))
def test_layouts_match_pymavlink(name: str) -> None:
    spec = ALL[name]
    cls = mavlink.mavlink_map[spec.msgid]
    assert spec.size == cls.unpacker.size
    assert spec.crc_extra == cls.crc_extra
    assert set(spec.fields) == set(spec.dtype.names or ())
