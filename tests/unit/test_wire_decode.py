"""The parser-free frame decoder builds the message pymavlink's parser builds (class, fields,
header, buffer, payload, CRC) for every message of the dialect over randomized values, and
leaves everything it should not take to that parser: bad CRCs, signed frames, MAVLink 1,
unknown ids, wrong lengths, cut-short frames."""

from __future__ import annotations

import struct
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm_base.wire.decode import frame_bounds, frame_fields, frame_message

INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
CLASSES = [mavlink.mavlink_map[k] for k in sorted(mavlink.mavlink_map)]


def _scalar(kind: str) -> st.SearchStrategy[Any]:
    if kind == "float":
        return st.floats(width=32, allow_nan=False)
    if kind == "double":
        return st.floats(allow_nan=False)
    lo, hi = INT_RANGES[kind]
    return st.one_of(st.just(0), st.just(lo), st.just(hi), st.integers(lo, hi))


def _field(kind: str, length: int) -> st.SearchStrategy[Any]:
    if kind == "char":  # text with NULs inside and at the end, as autopilots send it
        return st.binary(max_size=max(1, length)).map(lambda b: b.replace(b"\x00", b"a"))
    if length:
        return st.lists(_scalar(kind), min_size=length, max_size=length)
    return _scalar(kind)


@st.composite
def messages(draw: st.DrawFn) -> Any:
    cls = draw(st.sampled_from(CLASSES))
    lengths = [cls.array_lengths[cls.orders[k]] for k in range(len(cls.fieldnames))]
    args = [draw(_field(t, n)) for t, n in zip(cls.fieldtypes, lengths, strict=True)]
    return cls(*args)


def parsed(buf: bytes) -> Any:
    msgs = mavlink.MAVLink(None).parse_buffer(buf)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


def _same(ours: Any, theirs: Any) -> None:
    assert ours is not None
    assert type(ours) is type(theirs)
    assert vars(ours.get_header()) == vars(theirs.get_header())
    # every attribute: fields, raw strings, buffer, payload, CRC, signed flag
    mine = {k: v for k, v in vars(ours).items() if k != "_header"}
    assert mine == {k: v for k, v in vars(theirs).items() if k != "_header"}


@settings(max_examples=1500, deadline=None)
@given(
    msg=messages(),
    ids=st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)),
)
def test_every_message_decodes_as_pymavlink(msg: Any, ids: tuple[int, int, int]) -> None:
    mav = mavlink.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
    mav.seq = ids[2]
    buf = bytes(msg.pack(mav))
    assert frame_bounds(buf) == ([(0, len(buf))], len(buf))
    theirs = parsed(buf)
    _same(frame_message(buf, 0, len(buf)), theirs)
    # the wire fields: each scalar field's value, in wire order (arrays and text aside)
    cls = type(msg)
    fields = frame_fields(buf, 0, len(buf), cls.id)
    assert fields is not None and len(fields) == sum(cls.lengths)
    if sum(cls.lengths) == len(cls.lengths) and "char" not in cls.fieldtypes:
        assert fields == tuple(getattr(theirs, name) for name in cls.ordered_fieldnames)
    assert frame_fields(buf, 0, len(buf), 0 if cls.id else 1) is None  # not the id asked for


def test_each_message_of_the_dialect_once() -> None:
    """Not left to chance: every class, all fields zero and all at their maximum."""
    mav = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    for cls in CLASSES:
        lengths = [cls.array_lengths[cls.orders[k]] for k in range(len(cls.fieldnames))]
        for top in (False, True):
            args: list[Any] = []
            for kind, n in zip(cls.fieldtypes, lengths, strict=True):
                if kind == "char":
                    args.append(b"x" * (n or 1) if top else b"")
                    continue
                value = (
                    (
                        struct.unpack("<f", struct.pack("<f", 3.4e38))[0]
                        if kind == "float"
                        else 1e300
                    )
                    if kind in ("float", "double")
                    else INT_RANGES[kind][1]
                )
                value = value if top else 0
                args.append([value] * n if n else value)
            buf = bytes(cls(*args).pack(mav))
            _same(frame_message(buf, 0, len(buf)), parsed(buf))


def _heartbeat(mav: mavlink.MAVLink) -> bytes:
    return bytes(mavlink.MAVLink_heartbeat_message(2, 12, 81, 3, 4, 3).pack(mav))


def test_what_the_full_parser_must_see_is_left_to_it() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = _heartbeat(mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert frame_message(bytes(bad_crc), 0, len(bad_crc)) is None
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signed = _heartbeat(signer)
    assert frame_message(signed, 0, len(signed)) is None
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    legacy = bytes(
        mavlink.MAVLink_heartbeat_message(2, 12, 81, 3, 4, 3).pack(v1, force_mavlink1=True)
    )
    assert legacy[0] == 0xFE and frame_message(legacy, 0, len(legacy)) is None
    unknown = bytearray(good)
    unknown[7:10] = (0xFF, 0xFF, 0xFF)  # no such message id
    assert frame_message(bytes(unknown), 0, len(unknown)) is None
    assert frame_message(good + b"\x00", 0, len(good) + 1) is None  # bounds do not match length
    assert frame_message(good, 0, len(good), ids={0}) is not None
    for not_taken in (bytes(bad_crc), signed, bytes(unknown)):
        assert frame_fields(not_taken, 0, len(not_taken), 0) is None
    assert frame_fields(good + b"\x00", 0, len(good) + 1, 0) is None
    # wire order: custom_mode (uint32) first, then type, autopilot, base_mode, status, version
    assert frame_fields(good, 0, len(good), 0) == (3, 2, 12, 81, 4, 3)
    assert frame_message(good, 0, len(good), ids={1}) is None  # not one of the ids asked for
    # two heartbeats and a cut-short third: two frames, the rest for the full parser
    data = good + good + good[:12]
    frames, rest = frame_bounds(data)
    assert frames == [(0, len(good)), (len(good), 2 * len(good))] and rest == 2 * len(good)
    assert [frame_message(data, a, b) is not None for a, b in frames] == [True, True]
    assert frame_bounds(b"\x00garbage" + good) == ([], 0)
