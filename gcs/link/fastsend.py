"""A tick's setpoints (velocity, or position + velocity) through the vectorised encoder, one
call per link.

``Link.send_many`` packs one pymavlink message object per vehicle; at hundreds of vehicles and
20 Hz that Python work is most of a tick. Here the link's own sequence number and signing state
(the same ``mav`` object its other traffic uses, so both streams stay one rising sequence and
one rising timestamp) feed ``fastcodec.encode_velocity_setpoints``, and the packets go out
through ``Link.send_encoded``: counted, logged and routed exactly like ``send_many``'s.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.fastcodec import (
    SET_POSITION_TARGET_LOCAL_NED,
    Encoded,
    Signing,
    encode_rows,
    encode_velocity_setpoints,
    velocity_setpoint_values,
)
from gcs.link.setpoints import POSITION_VELOCITY_TYPE_MASK, VELOCITY_ONLY_TYPE_MASK
from gcs.link.signing import timestamp_now
from gcs.link.transport import Link


def encode_for_link(
    link: Link,
    sysids: ArrayLike,
    v_ned: ArrayLike,
    time_boot_ms: int,
    target_component: int = 0,
    p_ned: NDArray[np.floating] | None = None,
) -> Encoded:
    """Encode setpoints with ``link``'s ids, next sequence numbers and signing, and move its
    state past them (as ``Link.encode`` would have, packet by packet). Rows of ``p_ned`` that
    are finite make position + velocity setpoints; the rest (or all, without it) velocity."""
    mav = link.mav
    signing = None
    if link.signed:  # the timestamp follows real time (never back), as Link.encode does
        mav.signing.timestamp = max(mav.signing.timestamp, timestamp_now())
        signing = Signing(mav.signing.secret_key, mav.signing.link_id, mav.signing.timestamp)
    mask, p = _masks(p_ned)
    enc = encode_velocity_setpoints(
        time_boot_ms & 0xFFFFFFFF,
        sysids,
        target_component,
        v_ned,
        type_mask=mask,
        coordinate_frame=mavlink.MAV_FRAME_LOCAL_NED,
        p_ned=p,
        seq=mav.seq,
        src_system=mav.srcSystem,
        src_component=mav.srcComponent,
        signing=signing,
    )
    mav.seq = enc.next_seq
    if enc.next_timestamp is not None:
        mav.signing.timestamp = enc.next_timestamp
    return enc


def _masks(
    p_ned: NDArray[np.floating] | None,
) -> tuple[int | NDArray[np.int64], NDArray[np.float64] | None]:
    """type_mask per row (position + velocity where the position is finite) and the positions
    to encode (0 where unused)."""
    if p_ned is None:
        return VELOCITY_ONLY_TYPE_MASK, None
    p = np.asarray(p_ned, dtype=np.float64).reshape(-1, 3)
    with_position = np.isfinite(p).all(axis=1)
    mask = np.where(with_position, POSITION_VELOCITY_TYPE_MASK, VELOCITY_ONLY_TYPE_MASK)
    return mask.astype(np.int64), np.where(with_position[:, None], p, 0.0)


def send_velocity_setpoints(
    links: Sequence[Link],
    link_ids: NDArray[np.integer],
    sysids: NDArray[np.integer],
    v_ned: NDArray[np.floating],
    time_boot_ms: int,
    p_ned: NDArray[np.floating] | None = None,
) -> None:
    """One setpoint to each vehicle ``(link_ids[i], sysids[i])``: row i of ``v_ned``
    (north/east/down m/s), with row i of ``p_ned`` as its position target where that is finite
    (the vehicle's own local NED frame); one write per link. The unsigned links' packets are
    encoded in one call (numpy's cost is mostly per call: one call for 1000 rows costs about
    what one for 250 does), each link's run numbered from its own sequence; a signed link is
    encoded alone."""
    v = np.asarray(v_ned, dtype=np.float64).reshape(-1, 3)
    plain: dict[tuple[int, int], list[tuple[Link, NDArray[np.intp]]]] = {}
    for link_id in np.unique(link_ids).tolist():
        rows = np.flatnonzero(link_ids == link_id)
        link = links[link_id]
        if link.signed:
            p_rows = None if p_ned is None else p_ned[rows]
            enc = encode_for_link(link, sysids[rows], v[rows], time_boot_ms, p_ned=p_rows)
            link.send_encoded(enc.buf, enc.offsets.tolist(), sysids[rows].tolist())
        else:
            plain.setdefault((link.mav.srcSystem, link.mav.srcComponent), []).append((link, rows))
    for (src_system, src_component), group in plain.items():
        rows = np.concatenate([r for _, r in group])
        seqs = np.concatenate([link.mav.seq + np.arange(len(r)) for link, r in group])
        mask, p = _masks(None if p_ned is None else p_ned[rows])
        values = velocity_setpoint_values(
            time_boot_ms & 0xFFFFFFFF, sysids[rows], 0, v[rows],
            mask, mavlink.MAV_FRAME_LOCAL_NED, p,
        )  # fmt: skip
        enc = encode_rows(SET_POSITION_TARGET_LOCAL_NED, values, seqs, src_system, src_component)
        offsets = enc.offsets.tolist()
        at = 0
        for link, r in group:
            link.mav.seq = (link.mav.seq + len(r)) % 256
            link.send_encoded(enc.buf, offsets[at : at + len(r) + 1], sysids[r].tolist())
            at += len(r)


__all__ = ["encode_for_link", "send_velocity_setpoints"]
