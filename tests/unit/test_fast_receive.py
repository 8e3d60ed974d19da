"""The emulator's setpoint decoder builds the message pymavlink's parser builds (fields, header,
buffer, CRC) over randomized values, and leaves everything it should not take to that parser:
bad CRCs, signed frames, other messages, cut-short frames."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.fast_receive import fast_message, split_frames

f32 = st.floats(-1e6, 1e6, width=32)


def parsed(buf: bytes) -> object:
    mav = mavlink.MAVLink(None)
    msgs = mav.parse_buffer(buf)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


@settings(max_examples=200, deadline=None)
@given(
    ids=st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)),
    target=st.tuples(st.integers(0, 255), st.integers(0, 255)),
    frame=st.integers(0, 255),
    mask=st.integers(0, 65535),
    t=st.integers(0, 2**32 - 1),
    values=st.tuples(*[f32] * 11),
)
def test_setpoint_decodes_as_pymavlink(
    ids: tuple[int, int, int],
    target: tuple[int, int],
    frame: int,
    mask: int,
    t: int,
    values: tuple[float, ...],
) -> None:
    mav = mavlink.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
    mav.seq = ids[2]
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        t, target[0], target[1], frame, mask, *values
    )
    buf = bytes(msg.pack(mav))
    frames, rest = split_frames(buf)
    assert frames == [(0, len(buf))] and rest == len(buf)
    ours = fast_message(buf, 0, len(buf))
    theirs = parsed(buf)
    assert ours is not None
    assert ours.to_dict() == theirs.to_dict()  # type: ignore[attr-defined]
    assert vars(ours.get_header()) == vars(theirs.get_header())  # type: ignore[attr-defined]
    for name in ("_msgbuf", "_payload", "_crc", "_signed"):
        assert getattr(ours, name) == getattr(theirs, name), name


def _setpoint(mav: mavlink.MAVLink) -> bytes:
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        5, 1, 1, 1, 3527, 0, 0, 0, 1.0, -2.0, 0.5, 0, 0, 0, 0, 0
    )
    return bytes(msg.pack(mav))


def test_what_the_full_parser_must_see_is_left_to_it() -> None:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    good = _setpoint(mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert fast_message(bytes(bad_crc), 0, len(bad_crc)) is None
    heartbeat = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))
    assert fast_message(heartbeat, 0, len(heartbeat)) is None
    signer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signed = _setpoint(signer)
    assert fast_message(signed, 0, len(signed)) is None
    # two setpoints and a cut-short third: two frames, the rest for the full parser
    data = good + good + good[:20]
    frames, rest = split_frames(data)
    assert frames == [(0, len(good)), (len(good), 2 * len(good))] and rest == 2 * len(good)
    assert [fast_message(data, a, b) is not None for a, b in frames] == [True, True]
    assert split_frames(b"\x00garbage" + good) == ([], 0)
