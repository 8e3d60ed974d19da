"""What one tick's MAVLink costs: pymavlink per packet vs the vectorised ``swarm_base.wire.codec``
(encode) and ``swarm_base.wire.batch_decode`` (decode).

Encode: N velocity setpoints (SET_POSITION_TARGET_LOCAL_NED), as ``Link.encode`` builds them
(message object, ``pack``, sequence number) vs one ``encode_velocity_setpoints`` call split into
per-packet ``bytes``. Decode: N x 4 telemetry packets (HEARTBEAT, GLOBAL_POSITION_INT,
LOCAL_POSITION_NED, SYS_STATUS) in one buffer, ``parse_buffer`` vs ``decode``. Both unsigned
and signed. Figures are µs per packet, best of ``--repeat`` runs (printed, never asserted).

    python benchmarks/fastcodec.py
    python benchmarks/fastcodec.py --vehicles 250 --repeat 20
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.wire.setpoints import VELOCITY_ONLY_TYPE_MASK, velocity_setpoint
from swarm_base.wire import batch_decode as fd
from swarm_base.wire import codec as fc
from swarm_base.wire.signature import timestamp_now

KEY = bytes(range(32))


def best_us(fn: Callable[[], Any], repeat: int) -> float:
    """Best wall time of ``fn`` in µs (the least disturbed run)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e6


def _gcs_mav(signed: bool) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if signed:
        mav.signing.secret_key, mav.signing.link_id = KEY, 1
        mav.signing.timestamp = timestamp_now()
        mav.signing.sign_outgoing = True
    return mav


def encode_pymavlink(v: np.ndarray, signed: bool) -> Callable[[], list[bytes]]:
    mav = _gcs_mav(signed)
    sysids = [i % 255 + 1 for i in range(len(v))]

    def run() -> list[bytes]:
        out = []
        for sysid, (vn, ve, vd) in zip(sysids, v.tolist(), strict=True):
            out.append(velocity_setpoint(1234, sysid, 0, vn, ve, vd).pack(mav))
            mav.seq = (mav.seq + 1) & 0xFF
        return out

    return run


def encode_fast(v: np.ndarray, signed: bool) -> Callable[[], list[bytes]]:
    sysids = np.arange(len(v)) % 255 + 1
    state = {"seq": 0, "ts": timestamp_now()}

    def run() -> list[bytes]:
        enc = fc.encode_velocity_setpoints(
            1234,
            sysids,
            0,
            v,
            type_mask=VELOCITY_ONLY_TYPE_MASK,
            coordinate_frame=mavlink.MAV_FRAME_LOCAL_NED,
            seq=state["seq"],
            src_system=255,
            src_component=190,
            signing=fc.Signing(KEY, 1, state["ts"]) if signed else None,
        )
        state["seq"] = enc.next_seq
        state["ts"] = enc.next_timestamp or 0
        return enc.packets()

    return run


def telemetry(n: int, signed: bool, rng: np.random.Generator) -> bytes:
    """What n vehicles send in one tick: 4 packets each, as the emulator packs them."""
    out = []
    for i in range(n):
        mav = mavlink.MAVLink(None, srcSystem=i % 255 + 1, srcComponent=1)
        if signed:
            mav.signing.secret_key, mav.signing.link_id = KEY, 0
            mav.signing.timestamp = timestamp_now()
            mav.signing.sign_outgoing = True
        lat, lon = 473977418 + int(rng.integers(0, 10_000)), 85455938 + int(rng.integers(0, 1e4))
        x, y, z, vx, vy, vz = rng.normal(0, 10, 6).tolist()
        msgs = [
            mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3),
            mavlink.MAVLink_global_position_int_message(
                1000 + i, lat, lon, 500_000, 10_000, 120, -40, 3, 9000
            ),
            mavlink.MAVLink_local_position_ned_message(1000 + i, x, y, z, vx, vy, vz),
            mavlink.MAVLink_sys_status_message(
                0, 0, 0, 250, 12_000, 500, 0, 0, 0, 0, 0, 0, 87, 0, 0, 0
            ),
        ]
        for m in msgs:
            out.append(m.pack(mav))
            mav.seq = (mav.seq + 1) & 0xFF
    return b"".join(out)


def decode_pymavlink(buf: bytes, signed: bool) -> Callable[[], int]:
    def run() -> int:
        mav = mavlink.MAVLink(None)
        if signed:  # check the HMAC, as the link does (the stock check, not the verifier)
            mav.signing.secret_key = KEY
        return len(mav.parse_buffer(buf) or ())

    return run


def decode_fast(buf: bytes, signed: bool) -> Callable[[], int]:
    def run() -> int:
        dec = fd.decode(buf)
        if signed:
            fd.signature_ok(buf, dec.frames, KEY)
        for records in dec.messages.values():
            fd.latest_by_source(records)
        return dec.stats.frames

    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=10)
    args = ap.parse_args()
    n = args.vehicles
    rng = np.random.default_rng(1)
    v = rng.normal(0, 3, (n, 3))
    print(f"{n} vehicles, best of {args.repeat} runs, µs per packet")
    print(f"{'':28s}{'pymavlink':>12s}{'fastcodec':>12s}{'speed-up':>10s}")
    for signed in (False, True):
        tag = "signed" if signed else "unsigned"
        assert encode_pymavlink(v, signed)()[0][:10] == encode_fast(v, signed)()[0][:10]
        slow = best_us(encode_pymavlink(v, signed), args.repeat) / n
        fast = best_us(encode_fast(v, signed), args.repeat) / n
        print(f"{'encode setpoints ' + tag:28s}{slow:12.2f}{fast:12.2f}{slow / fast:9.1f}x")
        buf = telemetry(n, signed, rng)
        count = decode_pymavlink(buf, signed)()
        assert count == decode_fast(buf, signed)() == 4 * n, count
        slow = best_us(decode_pymavlink(buf, signed), args.repeat) / (4 * n)
        fast = best_us(decode_fast(buf, signed), args.repeat) / (4 * n)
        print(f"{'decode telemetry ' + tag:28s}{slow:12.2f}{fast:12.2f}{slow / fast:9.1f}x")


if __name__ == "__main__":
    main()
